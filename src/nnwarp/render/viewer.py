"""Interactive NNWarp with polyscope (``nnwarp view``): drag the model with the mouse.

A left click on the surface grabs the nearest boundary node; while the button is held,
a force ``k (target - start)`` along the drag pulls that node, ``start`` the node's
position at the click and ``target`` the point under the mouse (on the camera ray, at
the grabbed point's depth); NNWarp takes one step per drawn frame. The force does not
depend on the moving node's position, so the explicit coupling cannot go unstable. With
"drag pushes" unchecked the mouse orbits the camera instead. Without a display,
`run_viewer(..., screenshot=FILE)` renders one frame with polyscope's EGL backend
after a scripted pull on the node farthest from the anchors (or, in a scene with none,
from the nodes held in more components: `DragViewer.pulled_node`).

A scene (`scene_viewer`, ``nnwarp view SCENE.toml``) brings its own simulator: its
method, loads, ``[[bodies]]`` side by side and ``[[colliders]]``, which are drawn as
grey surface meshes ``collider_1``, ... (`nnwarp.render.export.collider_meshes`, the
shapes the renders and exports draw) and are not grabbed by a click.

polyscope is imported inside the functions (the optional ``view`` extra).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from nnwarp.errors import ParameterError, RenderError
from nnwarp.fem.loads import Gravity, PointForces
from nnwarp.files import atomic_write_with
from nnwarp.mesh.load import load_mesh
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.nn.nets import load_net_by_name_or_path, load_shipped_net
from nnwarp.render.export import collider_meshes
from nnwarp.sim.registry import build
from nnwarp.sim.run import run_simulation
from nnwarp.sim.setup import DT, GRAVITY, MATERIAL, POISSON, YOUNG, Body, Setup, Stepping
from nnwarp.sim.simulator import BuildOptions

SURFACE = "nnwarp"
SCREENSHOT_SUFFIXES = (".png", ".jpg", ".jpeg")
"""The image formats of `run_viewer`'s screenshot."""
COLLIDER_COLOR = (0.72, 0.72, 0.72)


def _polyscope() -> Any:
    try:
        import polyscope
    except ImportError as exc:
        raise RenderError(
            f"the viewer needs polyscope ({exc}); install the view extra:"
            " pip install 'nnwarp[view]'"
        ) from None
    return polyscope


class DragViewer:
    """An NNWarp simulator driven by one draggable point force.

    Parameters
    ----------
    simulator : an `NNWarpSimulator` (any object with ``mesh``, ``init_state``, ``step``).
    gravity : also apply gravity.
    pull : force per unit drag length, in units of ``young * mean edge length`` (about
        the stiffness of one node). A load on one node is resisted by the whole body,
        so the default 0.03 moves a beam's tip by about the drag length.
    young : Young's modulus used to scale `pull`.
    forces : (n,3) constant nodal loads (a scene's); replaces `gravity`.
    anchors : (k,) anchored nodes, drawn as points; default the simulator's.
    fixed_dofs : (j,) DOFs ``3 * node + component`` held besides the anchors' (a
        symmetry plane, plane strain); the scripted pull (`pulled_node`) avoids them.
    colliders : static colliders the simulator keeps the body out of, drawn; default
        the simulator's own (``simulator.colliders``), if any.
    """

    def __init__(
        self,
        simulator: Any,
        gravity: bool = False,
        pull: float = 0.03,
        young: float = YOUNG,
        forces: np.ndarray | None = None,
        anchors: np.ndarray | None = None,
        fixed_dofs: np.ndarray | None = None,
        colliders: Any = None,
    ) -> None:
        self.sim = simulator
        mesh: TetMesh = simulator.mesh
        self.mesh = mesh
        self.state = simulator.init_state()
        e = mesh.edges
        h = float(np.linalg.norm(mesh.X[e[:, 0]] - mesh.X[e[:, 1]], axis=1).mean())
        self.k = float(pull) * float(young) * h
        self.anchors = np.asarray(simulator.anchors if anchors is None else anchors, dtype=int)
        self.fixed_dofs = np.asarray([] if fixed_dofs is None else fixed_dofs, dtype=int)
        self.colliders = tuple(
            getattr(simulator, "colliders", ()) if colliders is None else colliders
        )
        if forces is not None:
            self.base = np.asarray(forces, dtype=np.float64)
            if self.base.shape != mesh.X.shape:
                raise RenderError(
                    f"the viewer's loads have shape {self.base.shape}, the mesh {mesh.X.shape}"
                )
        elif gravity:  # with the simulator's own density (its linear body's)
            density = getattr(simulator, "linear", simulator).body.density
            self.base = Gravity(GRAVITY, density).nodal_forces(mesh.X, mesh.node_volumes)
        else:
            self.base = 0.0 * mesh.X
        self.grab: int | None = None
        self.start: np.ndarray | None = None
        self.target: np.ndarray | None = None

    def pull_node(self, node: int | None, target: np.ndarray | None = None) -> None:
        """Grab `node` (None: release) and drag it toward `target` (3,)."""
        self.grab = node
        self.start = None if node is None else self.positions[node].copy()
        self.target = None if target is None else np.asarray(target, dtype=float)

    @property
    def positions(self) -> np.ndarray:
        """(n,3) current deformed positions."""
        return self.mesh.X + self.state.u

    def pulled_node(self) -> int:
        """The boundary node the scripted pull drags: among the boundary nodes held in
        the fewest components, the one farthest from the nodes held in more (the anchors,
        where there are some); where no node is held in more, the one farthest from the
        body's centre."""
        from scipy.spatial import cKDTree

        X = self.mesh.X
        held = np.zeros(len(X), dtype=int)
        np.add.at(held, self.fixed_dofs // 3, 1)
        held[self.anchors] = 3
        nodes = self.mesh.boundary_nodes
        free = nodes[held[nodes] == held[nodes].min()]
        more = X[held > held[nodes].min()]
        if not len(more):
            more = self.mesh.bounding_sphere[0][None, :]
        far = cKDTree(more).query(X[free])[0]
        return int(free[np.argmax(far)])

    def nearest_surface_node(self, p: np.ndarray) -> int:
        """The boundary node nearest a point (3,) in the current pose."""
        nodes = self.mesh.boundary_nodes
        d = np.linalg.norm(self.positions[nodes] - np.asarray(p, dtype=float), axis=1)
        return int(nodes[np.argmin(d)])

    def forces(self) -> np.ndarray:
        """(n,3) external forces: the base load plus the drag spring."""
        if self.grab is None or self.target is None or self.start is None:
            return self.base
        f = self.k * (self.target - self.start)
        pf = PointForces(np.array([self.grab]), f[None, :])
        return self.base + pf.nodal_forces(self.mesh.X, np.empty(0))

    def advance(self) -> None:
        """One simulation step under the current forces (`run_simulation`'s checks)."""
        self.state = run_simulation(self.sim, self.forces(), 1, state=self.state).state

    def handle_mouse(self, ps: Any) -> None:
        """Grab, drag and release from polyscope's imgui mouse state (user callback)."""
        im = ps.imgui
        io = im.GetIO()
        if io.WantCaptureMouse or not im.IsMousePosValid():
            return
        mouse = tuple(io.MousePos)
        if im.IsMouseClicked(0):
            pick = ps.pick(screen_coords=mouse)
            hit = pick.is_hit and pick.structure_name == SURFACE
            self.pull_node(self.nearest_surface_node(pick.position) if hit else None)
        if self.start is not None and im.IsMouseDown(0):
            cam = np.asarray(ps.get_view_camera_parameters().get_position(), dtype=float)
            ray = np.asarray(ps.screen_coords_to_world_ray(mouse), dtype=float)
            if not np.all(np.isfinite(ray)):
                return
            ray /= max(np.linalg.norm(ray), 1e-300)
            depth = float((self.start - cam) @ ray)
            self.target = cam + depth * ray
        if im.IsMouseReleased(0):
            self.pull_node(None)


def _show_drag(ps: Any, viewer: DragViewer) -> None:
    if viewer.start is None or viewer.target is None:
        if ps.has_curve_network("drag"):
            ps.get_curve_network("drag").set_enabled(False)
        return
    line = np.array([viewer.start, viewer.target])
    c = ps.register_curve_network("drag", line, np.array([[0, 1]]), color=(0.9, 0.2, 0.1))
    c.set_enabled(True)


def _register(ps: Any, viewer: DragViewer) -> Any:
    """The body (returned), its anchors and the colliders as polyscope structures."""
    mesh = viewer.mesh
    surf = ps.register_surface_mesh(SURFACE, viewer.positions, np.asarray(mesh.boundary_faces))
    surf.set_color((0.35, 0.55, 0.85))
    anchored = ps.register_point_cloud("anchors", mesh.X[viewer.anchors])
    anchored.set_color((0.2, 0.2, 0.2))
    anchored.set_radius(0.004)
    for name, V, F in collider_meshes(mesh, viewer.colliders):
        obstacle = ps.register_surface_mesh(name, V, F)
        obstacle.set_color(COLLIDER_COLOR)
    return surf


def _init(ps: Any, headless: bool) -> None:
    if not headless and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        # said before polyscope is touched: its failed init left an atexit hook that
        # printed a RuntimeError traceback after this error
        raise RenderError(
            "cannot open a window: no display (DISPLAY and WAYLAND_DISPLAY are unset);"
            " pass --screenshot FILE to render one headless frame with EGL"
        )
    ps.set_use_prefs_file(False)  # no imgui.ini / .polyscope.ini in the working directory
    try:
        if headless:
            ps.set_allow_headless_backends(True)
            ps.init("openGL3_egl")
        else:
            ps.init()
    except Exception as exc:  # polyscope raises a plain RuntimeError from C++
        if headless:
            raise RenderError(f"cannot render headless: no display and no EGL ({exc})") from None
        raise RenderError(
            f"cannot open a window: no display ({exc}); pass --screenshot FILE to render"
            " one headless frame with EGL"
        ) from None
    ps.set_up_dir("y_up")
    ps.set_ground_plane_mode("shadow_only")


def check_screenshot(path: str | Path) -> None:
    """Refuse a screenshot name polyscope cannot write (it only logs an unknown format,
    and an empty file replaced the target)."""
    if Path(path).suffix.lower() not in SCREENSHOT_SUFFIXES:
        raise ParameterError(f"{path}: a screenshot must end in {' or '.join(SCREENSHOT_SUFFIXES)}")


def run_viewer(
    viewer: DragViewer, screenshot: str | Path | None = None, frames: int = 30
) -> Path | None:
    """Open the interactive window, or write one headless frame.

    Parameters
    ----------
    viewer : the simulator with its drag force.
    screenshot : image file (.png); when given, no window opens: the node farthest
        from the anchors (`DragViewer.pulled_node`) is pulled down by 0.3 bounding radii
        for `frames` steps, the frame is rendered with EGL and written atomically.
    frames : steps before the screenshot.

    Returns
    -------
    The screenshot path, or None after the window closes.
    """
    if screenshot is not None:
        check_screenshot(screenshot)
    ps = _polyscope()
    _init(ps, headless=screenshot is not None)
    surf = _register(ps, viewer)
    if screenshot is not None:
        mesh = viewer.mesh
        node = viewer.pulled_node()
        r = mesh.bounding_sphere[1]
        viewer.pull_node(node, mesh.X[node] + np.array([0.0, -0.3 * r, 0.0]))
        for _ in range(frames):
            viewer.advance()
        surf.update_vertex_positions(viewer.positions)
        _show_drag(ps, viewer)
        path = Path(screenshot)

        def shoot(tmp: str) -> None:
            ps.screenshot(tmp, transparent_bg=False)
            if not os.path.getsize(tmp):
                raise RenderError(f"{path}: polyscope wrote no image (its log says why)")

        atomic_write_with(path, shoot)
        return path
    state = {"push": True}

    def callback() -> None:
        im = ps.imgui
        changed, state["push"] = im.Checkbox("drag pushes (uncheck to orbit)", state["push"])
        if changed:
            ps.set_navigation_style("none" if state["push"] else "turntable")
        if im.Button("reset"):
            viewer.state = viewer.sim.init_state()
        if state["push"]:
            viewer.handle_mouse(ps)
        viewer.advance()
        surf.update_vertex_positions(viewer.positions)
        _show_drag(ps, viewer)

    ps.set_navigation_style("none")
    ps.set_user_callback(callback)
    ps.show()
    return None


def make_viewer(
    mesh: str,
    anchors: str | None = None,
    net: str | None = None,
    material: str = MATERIAL,
    young: float = YOUNG,
    poisson: float = POISSON,
    dt: float = DT,
    gravity: bool = False,
    pull: float = 0.03,
) -> DragViewer:
    """A `DragViewer` over NNWarp for a mesh spec (file, "beam" or a beam shape).

    Parameters
    ----------
    mesh, anchors : see `nnwarp.mesh.load.load_mesh`.
    net : net file (.npz) or a shipped net's name; default the shipped net of `material`.
    material, young, poisson : the net's material and the linear model's constants.
    dt : time step (implicit Euler), with the default Rayleigh damping
        (`nnwarp.sim.setup.RAYLEIGH`).
    gravity, pull : see `DragViewer`.
    """
    tet, nodes = load_mesh(mesh, anchors)
    if net:
        mlp = load_net_by_name_or_path(net, expect_material=material)
    else:
        mlp = load_shipped_net(material)
    setup = Setup(Body(tet, nodes, material, young, poisson), Stepping(dt=dt))
    sim = build("nnwarp", setup, BuildOptions(net=mlp, net_dtype="float64"))
    return DragViewer(sim, gravity=gravity, pull=pull, young=young)


def scene_viewer(built: Any, pull: float = 0.03) -> DragViewer:
    """A `DragViewer` over a built scene (`nnwarp.scene.build_simulator`'s result): its
    simulator (contact and ``[[bodies]]`` included), its loads, every body's anchors and
    held DOFs in the stacked numbering, its colliders; the drag scaled by the first body's
    Young's modulus."""
    sim = built.simulator
    bodies = built.bodies or (built.setup,)
    first = np.cumsum([0, *(b.mesh.n_nodes for b in bodies)])[:-1]
    pairs = list(zip(bodies, first, strict=True))
    return DragViewer(
        sim,
        pull=pull,
        young=built.setup.body.young,
        forces=built.forces,
        anchors=np.concatenate([b.anchors + o for b, o in pairs]),
        fixed_dofs=np.concatenate([b.body.fixed_dofs + 3 * o for b, o in pairs]),
        colliders=getattr(sim, "colliders", ()),
    )
