"""Side-by-side comparison of NNWarp with its baselines on one mesh (Luo et al. 2020,
Sec. 6, "Comparison with existing geometry warping methods", Fig. 13).

Every method runs the same mesh, anchors, external force, integrator, time step,
Rayleigh damping and number of frames:

- ``linear``: plain linear elasticity (`nnwarp.sim.linear.LinearSimulator`);
- ``modal``: modal warping (Choi and Ko 2005, `nnwarp.sim.baselines`);
- ``rotation-strain``: rotation-strain warping with Poisson reconstruction (Huang et
  al. 2011, `nnwarp.sim.baselines`);
- ``corotational``: co-rotational linear FEM, per-element stiffness warping refactorized
  every step (Mueller et al. 2002, `nnwarp.sim.corotational`);
- ``rotated``: the force-rotated linear step of NNWarp's Eq. 6 without the net (NNWarp
  with a zero correction): what the net's warp is added to;
- ``nnwarp``: the NNWarp simulator with a trained net (`nnwarp.sim.nnwarp`); with
  ``CompareConfig(refine=K)`` each step (or the static pose) is refined by K
  quasi-Newton iterations toward the material's solution (`nnwarp.sim.refine`);
- ``full``: full nonlinear FEM of the chosen material, the ground truth
  (`nnwarp.sim.full.FullSimulator`), always run.

With ``net="auto"`` the ``nnwarp`` row is NNWarp chosen for the body without a
reference (`nnwarp.evaluate.choice.choose_static`): the beam-trained net, the
family-trained net and, with ``CompareConfig.domains``, NNWarp substructured, whichever
static pose has the smallest error estimate (``CompareConfig.choose_by``); the row's
"choice" says which and why. In a dynamic comparison the net is chosen so (the full-space
nets only) and then run. `nnwarp compare --static` does this by default on every mesh
but a beam (`default_net`).

Every row also carries the physics check of its last pose against the material
(`nnwarp.sim.residual`): the relative equilibrium residual (static) or step residual
(dynamic), and the number of elements with det F < 0.1.

Per method and frame the relative L2 error ``||u - u_full|| / ||u_full||``
(`nnwarp.evaluate.metrics.relative_l2`) is recorded; the table reports its mean over
all frames and at the last frame (the settled pose under heavy damping), and the wall
time of one `step` (the median over the frames: robust to a shared, busy CPU). `markdown_table`,
`plot_errors` and `render_final` (via `nnwarp.evaluate.render.render_comparison`) turn
the result into a table, a bar chart and side-by-side renders.

With ``CompareConfig(static=True)`` every method gives its equilibrium under the load
instead (`static_pose`): the settled shape, free of the damping model and of the time
a heavily damped run needs to settle (the beam under gravity at E = 2e3 creeps for
~10 s). Linear: K u = f; modal and rotation-strain warping: the warp of that u; co-
rotational FEM: its equilibrium; NNWarp: the fixed point a = K^-1 R(a)^T f, warped
(`NNWarpSimulator.quasi_static`); full FEM: Newton (`nnwarp.sim.full.solve_static`).
A static comparison also checks whether the load buckles the body (`nnwarp.sim.
stability.linear_stability`, the result's "stability" and the table's last lines): past
the linear branch's first buckling load full FEM's equilibrium lies on another branch,
and a warning says that the errors against it do not measure the warps.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from nnwarp.errors import NNWarpError, ParameterError
from nnwarp.evaluate.choice import SETTLE as CHOICE_SETTLE
from nnwarp.evaluate.choice import Choice, candidate_nets, choose_static
from nnwarp.evaluate.metrics import relative_l2
from nnwarp.evaluate.reference_store import REFERENCE_SETTINGS, ReferenceStore
from nnwarp.fem.loads import DirectionalField, ForceField, Gravity
from nnwarp.files import atomic_write_bytes, atomic_write_with
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.sim.dynamics_fix import AUTO, DEFAULT_FIX, resolve_fix
from nnwarp.sim.registry import METHODS as REGISTRY
from nnwarp.sim.registry import build, parse_methods, warping_baselines
from nnwarp.sim.residual import PhysicsCheck, Residual, setup_check
from nnwarp.sim.run import run_simulation
from nnwarp.sim.setup import (
    DENSITY,
    DT,
    GRAVITY,
    INTEGRATOR,
    MATERIAL,
    POISSON,
    RAYLEIGH,
    REFERENCE_DAMPING,
    YOUNG,
    Body,
    Setup,
    Stepping,
)
from nnwarp.sim.simulator import BuildOptions, Simulator
from nnwarp.sim.stability import linear_stability
from nnwarp.sim.state import State
from nnwarp.substructure.domains import Domains
from nnwarp.substructure.simulate import build_substructured

METHODS: tuple[str, ...] = tuple(REGISTRY)
"""The built-in method names, in table order; `run_comparison` accepts every method of
`nnwarp.sim.registry.METHODS`, also those registered later."""


def default_net(spec: str, static: bool) -> str:
    """`nnwarp compare`'s NNWarp net when none is named: "auto" (`run_comparison`'s
    choice) in a static comparison of a mesh that is not a beam, else "shipped".

    A beam (``"beam"``, a generated beam shape, the authors' training beam
    ``dummybar``) is the shipped net's own ground, where the paper's figures come from,
    so it keeps the shipped net; and the choice needs static poses.
    """
    from nnwarp.mesh.generate import BEAM_KINDS

    beam = spec == "beam" or spec in BEAM_KINDS or Path(spec).name.startswith("dummybar")
    return "auto" if static and not beam else "shipped"


def beside_domains(spec: str, n_tets: int) -> str | None:
    """The substructuring domains shipped with a mesh file: the one ``*.domains.txt`` in
    its folder that is for its tet count (the authors ship ``dragon4.domains.txt`` beside
    ``dragon.1``); None when there is none, or several, or the mesh is not a file."""
    from nnwarp.errors import MeshError
    from nnwarp.mesh.io import read_domains
    from nnwarp.mesh.shipped import find_mesh, present

    path = Path(spec)
    if not present(path):
        path = find_mesh(spec)
        if path is None:
            return None
    found = []
    for candidate in sorted(Path(path).parent.glob("*.domains.txt")):
        try:
            read_domains(candidate, n_tets)
        except MeshError:
            continue
        found.append(str(candidate))
    return found[0] if len(found) == 1 else None


def method_label(method: str) -> str:
    """A method's name in tables and plots (its registry label)."""
    return "NNWarp substructured" if method == SUBSTRUCTURED else REGISTRY[method].label


@dataclass(frozen=True)
class CompareConfig:
    """The shared set-up of every method in a comparison.

    Parameters
    ----------
    material : nonlinear material of the ground truth (and of NNWarp's net).
    young, poisson, density : Young's modulus (Pa), Poisson's ratio, kg / m^3.
    rayleigh : (alpha, beta) Rayleigh damping, C = alpha M + beta K.
    damping : the K of the damping of full FEM and co-rotational FEM, "tangent" (default,
        `nnwarp.sim.setup.REFERENCE_DAMPING`: the step's tangent, resp. warped,
        stiffness, which does not damp rigid rotation; see
        `nnwarp.sim.full.FullSimulator`) or "rest" (K0, as in every other method). The
        linear and warped methods damp with K0 in their unrotated linear state, which
        does not see the rotation either.
    integrator : "implicit-euler" or "newmark".
    dt : time step in seconds.
    frames : number of time steps.
    gravity : (3,) gravity acceleration, used when `direction` is None.
    direction : (3,) direction of a uniform body force instead of gravity.
    magnitude : that body force per unit volume.
    static : compare equilibria under the load instead of a run (`static_pose`); each
        method then also steps `timing_frames` frames from rest (with rayleigh, damping,
        integrator and dt) for its frame time, and frames is unused.
    timing_frames : frames timed per method in a static comparison.
    net_dtype : "float32" (default, the fast path also timed by benchmarks/runtime.py;
        outputs within ~1e-7 relative of float64) or "float64": NNWarp's net precision.
    refine : quasi-Newton iterations that refine NNWarp's steps, or its static pose
        (0: none; see `nnwarp.sim.refine`).
    dynamics_fix : NNWarp's correction of its linear dynamics (`nnwarp.sim.dynamics_fix`:
        "auto", the default, is "warp-energy-turn" on the CPU; "none" is the paper's
        NNWarp; "warp-energy", "warp-energy-sqrt", "warp-inertia", "rayleigh"); the other
        methods ignore it.
    domains : substructuring domains of the "substructured" row: an NNWarp
        ``*.domains.txt`` file or "auto" (CoACD convex decomposition); None: no such
        row. Its static pose is settled by its own dynamics (`SETTLE`).
    workers : processes the substructured domains are stepped in (1 or 2).
    fixed_dofs : DOFs ``3 * node + component`` held in some components only, besides
        the anchors (an anchor DOF file's partially listed nodes,
        `nnwarp.mesh.load.load_constrained`); default none.
    choose_by : what ``net="auto"`` minimizes over its candidates
        (`nnwarp.evaluate.choice.CRITERIA`: "estimate", "potential", "residual").
    choice_domains : domains of ``net="auto"``'s substructured candidate when `domains`
        is None (no substructured row then): `nnwarp compare` passes the domains file it
        finds beside the mesh (`beside_domains`).
    net_label : NNWarp's net as the reports name it (`nnwarp compare` passes its --net:
        "shipped", "auto", a shipped net's name or a file); the comparison's tables and
        JSON said no net at all, so two runs of different nets read alike. Default:
        "shipped", "auto" or "given (its material)" by `run_comparison`'s net (a net
        given there read "shipped").
    """

    material: str = MATERIAL
    young: float = YOUNG
    poisson: float = POISSON
    density: float = DENSITY
    rayleigh: tuple[float, float] = RAYLEIGH
    damping: str = REFERENCE_DAMPING
    integrator: str = INTEGRATOR
    dt: float = DT
    frames: int = 100
    gravity: tuple[float, float, float] = GRAVITY
    direction: tuple[float, float, float] | None = None
    magnitude: float = 1.0
    static: bool = False
    timing_frames: int = 20
    net_dtype: str = "float32"
    refine: int = 0
    dynamics_fix: str = AUTO
    domains: str | None = None
    workers: int = 1
    fixed_dofs: tuple[int, ...] = ()
    choose_by: str = "estimate"
    choice_domains: str | None = None
    net_label: str | None = None

    def field(self) -> ForceField:
        """The external force field of the comparison (gravity takes the body's density)."""
        if self.direction is not None:
            return DirectionalField(tuple(float(c) for c in self.direction), self.magnitude)
        return Gravity(tuple(float(c) for c in self.gravity))

    def setup(self, mesh: TetMesh, anchors: np.ndarray) -> Setup:
        """The `nnwarp.sim.setup.Setup` every method of the comparison is built from."""
        body = Body(
            mesh,
            anchors,
            self.material,
            self.young,
            self.poisson,
            self.density,
            np.asarray(self.fixed_dofs),  # Body refuses floats (0.5 was cast to DOF 0)
        )
        stepping = Stepping(self.integrator, self.dt, self.rayleigh, self.damping)
        return Setup(body, stepping, (self.field(),))

    def options(
        self,
        net: object | None = None,
        progress: Callable[[str], None] | None = None,
        static: bool = False,
    ) -> BuildOptions:
        """The builders' options: NNWarp's net, its precision, refinement and dynamics fix,
        where full FEM's static Newton solve reports its steps, and whether the simulator
        only solves static problems (`BuildOptions.static`: no step matrix factorized)."""
        return BuildOptions(
            net=net,
            net_dtype=self.net_dtype,
            refine=self.refine,
            dynamics_fix=self.dynamics_fix,
            progress=progress,
            static=static,
        )


SUBSTRUCTURED = "substructured"
"""The row of NNWarp substructured on ``CompareConfig.domains`` (not a registry method:
it needs the domains)."""

SETTLE = CHOICE_SETTLE
"""The stepping that settles the substructured row's static pose (the paper's damped
dynamics; its equilibrium does not depend on it)."""


def comparison_domains(mesh: TetMesh, anchors: np.ndarray, spec: str, workers: int = 1) -> Domains:
    """The substructuring `Domains` of a comparison: a domains file or "auto" (CoACD);
    with ``workers`` 2 (``--workers 2``) at least two of them, else a `ParameterError`
    naming the option."""
    if spec == "auto":
        from nnwarp.substructure.decompose import decompose  # needs coacd

        domains = Domains.from_labels(mesh, decompose(mesh, anchors=anchors), anchors)
    else:
        with warnings.catch_warnings():
            # the authors' files have a few stray tets; the merges of anchored domains
            # and of loops are said (a T of three domains ran as one, unsaid)
            warnings.filterwarnings("ignore", message=r".*moved \d+ stray tet")
            domains = Domains.from_file(mesh, spec, anchors)
    if workers == 2 and domains.n_domains < 2:
        raise ParameterError(
            "--workers 2 steps the substructured row's domains split over two processes, and"
            f" --domains {spec} gives {domains.n_domains} domain; give --workers 1 or domains"
            " with at least two"
        )
    return domains


def build_simulator(
    method: str,
    mesh: TetMesh,
    anchors: np.ndarray,
    config: CompareConfig,
    net: object | None = None,
    progress: Callable[[str], None] | None = None,
    static: bool = False,
) -> Simulator:
    """One method's simulator under the comparison's set-up (`nnwarp.sim.registry.build`).

    Parameters
    ----------
    method : a `METHODS` name.
    mesh, anchors : rest mesh and (k,) anchored nodes.
    config : shared set-up.
    net : NNWarp's network (default the shipped net of ``config.material``).
    progress : called with a line per load step and Newton iteration of full FEM's (and
        co-rotational FEM's) static solve.
    static : it is built for static solves only (`BuildOptions.static`).
    """
    setup = config.setup(mesh, anchors)
    if method == SUBSTRUCTURED:
        if config.domains is None:
            raise ParameterError("the substructured row needs domains (--domains FILE|auto)")
        if config.static:
            setup = Setup(setup.body, SETTLE, setup.loads)
        domains = comparison_domains(mesh, anchors, config.domains, config.workers)
        return build_substructured(setup, config.options(net), domains, config.workers)
    return build(method, setup, config.options(net, progress, static))


def simulate(
    sim: Simulator, forces: np.ndarray, frames: int, check: PhysicsCheck | None = None
) -> tuple[np.ndarray, np.ndarray, list[Residual]]:
    """Run `frames` steps from rest under constant forces (`nnwarp.sim.run.run_simulation`).

    Parameters
    ----------
    sim : the simulator; forces : (n,3); frames : number of steps.
    check : if given, each step's physics check (outside the timed part).

    Returns
    -------
    us : (frames,n,3) displacement after each step.
    seconds : (frames,) wall time of each step.
    residuals : each step's `Residual` (empty without a check).
    """
    us = np.empty((frames, *forces.shape))
    residuals: list[Residual] = []

    def record(k: int, before: State, new: State, f: np.ndarray) -> None:
        if check is not None:
            residuals.append(check.step(before, new.u, f))
        us[k] = new.u

    result = run_simulation(sim, forces, frames, after_step=record)
    return us, result.seconds, residuals


def _static_row(
    method: str,
    sim: object,
    forces: np.ndarray,
    reference,
    timing_frames: int,
    check: PhysicsCheck,
    solved: tuple[np.ndarray, bool, float] | None = None,
) -> tuple[dict, object]:
    """One method's static row (error of its equilibrium, solve seconds, its physics
    check) and its ms a frame over `timing_frames` dynamic frames from rest; `solved`:
    the equilibrium (u, converged, seconds) when it was already computed."""
    if solved is None:
        t0 = time.perf_counter()
        u, converged = sim.equilibrium(forces)
        seconds = time.perf_counter() - t0
    else:
        u, converged, seconds = solved
    error = 0.0 if reference is None else relative_l2(u, reference)
    residual = check.static(u, forces)
    # the static pose's refinement, read before the timing frames refine their steps
    # (the row reported the last frame's: 1 iteration to 5e-7 beside a pose at 0.315)
    refined = getattr(sim, "last_refine", None)
    _, frame_seconds, _ = simulate(sim, forces, timing_frames)
    row = {
        "mean_error": error,
        "final_error": error,
        "max_error": error,
        "errors": [error],
        "solve_s": seconds,
        "converged": converged,
        "ms_per_frame": 1e3 * float(np.median(frame_seconds)),
        "max_displacement": float(np.linalg.norm(u, axis=1).max()),
        "residual": residual.relative,
        "inverted": residual.inverted,
        "min_j": residual.min_j,
    }
    if refined is not None:
        row["refine"] = {"start": refined.start, "residuals": list(refined.residuals)}
    return row, u


def run_comparison(
    mesh: TetMesh,
    anchors: np.ndarray,
    methods: Sequence[str] = METHODS,
    config: CompareConfig | None = None,
    net: object | None = None,
    progress: Callable[[str], None] | None = None,
    on_row: Callable[[dict], None] | None = None,
    reference_folder: str | Path | None = None,
) -> dict:
    """Run every method under one set-up and measure it against full FEM.

    Parameters
    ----------
    mesh, anchors : rest mesh and (k,) anchored nodes.
    methods : `METHODS` names (a list, or one string such as ``"linear,modal"``);
        "full" (the reference) is always run.
    config : shared set-up, default `CompareConfig()`.
    net : NNWarp's network (default the shipped net of the material), or "auto": the
        ``nnwarp`` row is chosen among the candidates of `nnwarp.evaluate.choice`.
    progress : called with a line after each method.
    on_row : called after each method (before its progress line) with the result so
        far, as `to_json` gives it: what an interrupted ``nnwarp compare`` keeps.
    reference_folder : keep full FEM's reference there, and take it from there when a
        comparison with the same mesh, anchors, forces, material and stepping kept it
        (`nnwarp.evaluate.reference_store`; the row then says ``"reused"``: its path,
        with that run's timings); None: solved every time.

    Returns
    -------
    dict with "mesh" (name, nodes, tets), "config", "methods" (name -> "mean_error",
    "final_error", "max_error", "errors" (frames,), "ms_per_frame", "setup_s",
    "max_displacement"; with ``net="auto"`` the nnwarp row's "choice") and "final"
    (name -> (n,3) last displacement, a numpy array; dropped by `to_json`).
    """
    config = CompareConfig() if config is None else config
    if not isinstance(config, CompareConfig):
        raise ParameterError(f"config must be a CompareConfig, got {type(config).__name__}")
    if config.net_label is None:  # a net given here is not the shipped one (it read so)
        given = net is not None and not isinstance(net, str)
        trained = (getattr(net, "metadata", None) or {}).get("material") if given else None
        label = "given" if given else "shipped" if net is None else str(net)
        config = replace(config, net_label=f"{label} ({trained})" if trained else label)
    for name in ("frames", "timing_frames") if config.static else ("frames",):
        count = getattr(config, name)
        if isinstance(count, bool) or not (isinstance(count, int | np.integer) and count >= 1):
            raise ParameterError(f"{name} must be an integer >= 1, got {count!r}")
    # one name or "linear,modal" (a string was iterated: the methods l, i, n, e, a, r)
    methods = [m.strip() for m in methods.split(",")] if isinstance(methods, str) else list(methods)
    substructured = SUBSTRUCTURED in methods or config.domains is not None
    rest = [m for m in methods if m != SUBSTRUCTURED]
    methods = parse_methods(rest) if rest or not substructured else []
    order = ["full"] + [m for m in methods if m != "full"]
    if substructured:
        order.append(SUBSTRUCTURED)
    if substructured and config.workers == 2 and config.domains not in (None, "auto"):
        comparison_domains(mesh, anchors, config.domains, 2)  # refused before any row runs
    if substructured and not config.static and config.integrator != "implicit-euler":
        raise ParameterError(  # (as the substructured row would, after every other row)
            f"the substructured row steps with implicit Euler only, got {config.integrator!r}"
            " (--integrator implicit-euler, or --static: it settles with its own stepping)"
        )
    setup = config.setup(mesh, anchors)
    forces = setup.forces()
    auto = isinstance(net, str) and net == "auto"
    if isinstance(net, str) and not auto:
        raise ParameterError(f'net must be a net object, None or "auto", got {net!r}')
    choice = None
    nets: dict[str, object] = {}
    if auto and "nnwarp" in order:
        choice, nets = _choose(mesh, anchors, config, setup, forces, substructured, progress)
        # the chosen net (the substructured candidate runs the family net where there is one)
        net = nets.get("family" if choice.name == SUBSTRUCTURED else choice.name)
    elif auto:
        net = None
    reference = None
    rows: dict[str, dict] = {}
    final: dict[str, np.ndarray] = {}
    check = setup_check(setup)
    stability = None
    if config.static:  # does the load buckle the body? (seconds; minutes for the solves)
        check.body.assembler.check_static_support()  # a clear error before its warnings
        try:
            stability = linear_stability(check.body, forces)
        except NNWarpError as exc:
            warnings.warn(f"{mesh.name}: no buckling check: {exc}", stacklevel=2)
        if stability is not None and stability.buckles:
            warnings.warn(
                f"{mesh.name}: {stability.reason}; full FEM's equilibrium lies on another"
                " branch than the linear one every warp starts from, so the errors below do"
                " not measure the warps",
                stacklevel=2,
            )
    store = None
    if reference_folder is not None:
        unused = "frames" if config.static else "timing_frames"
        settings = {k: getattr(config, k) for k in REFERENCE_SETTINGS if k != unused}
        store = ReferenceStore(reference_folder, mesh.X, mesh.tets, anchors, forces, settings)
    for method in order:
        kept = store.load() if method == "full" and store is not None else None
        if kept is not None:  # full FEM's reference, solved by an earlier comparison
            rows["full"], reference = kept
            rows["full"]["reused"] = str(store.path)
            final["full"] = reference if config.static else reference[-1]
            if on_row is not None:
                on_row(_result(mesh, anchors, config, rows, stability))
            if progress is not None:
                progress(f"full: reused {store.path} (its timings are of the run that solved it)")
            continue
        t0 = time.perf_counter()
        # a static comparison's Newton solves report their steps (minutes on a big mesh)
        newton = progress if config.static and method in ("full", "corotational") else None
        built, built_config = method, config
        if method == "nnwarp" and choice is not None and choice.name == SUBSTRUCTURED:
            # the chosen substructured NNWarp (on the domains found beside the mesh too)
            built = SUBSTRUCTURED
            built_config = replace(config, domains=config.domains or config.choice_domains)
        row_net, row_net_name = net, None
        if method == SUBSTRUCTURED and choice is not None:  # its pose is the candidate's:
            # the candidate's net (`choose_static`'s domain net), not the chosen full-space
            # one (the row's error and its timed frames were of two nets)
            row_net_name = "family" if "family" in nets else next(iter(nets))
            row_net = nets[row_net_name]
        sim = build_simulator(built, mesh, anchors, built_config, row_net, newton)
        try:  # its worker process (substructured, workers = 2) stops on any way out
            setup_s = time.perf_counter() - t0
            if config.static:
                solved = None
                if choice is not None and method in ("nnwarp", SUBSTRUCTURED):
                    solved = _chosen_pose(
                        choice,
                        method,
                        sim,
                        forces,
                        config,
                        lambda: build_simulator("nnwarp", mesh, anchors, config, net),
                    )
                rows[method], final[method] = _static_row(
                    method, sim, forces, reference, config.timing_frames, check, solved
                )
                rows[method]["setup_s"] = setup_s
                if row_net_name is not None:
                    rows[method]["net"] = row_net_name
                if built == SUBSTRUCTURED:  # its frames are the settling ones (`SETTLE`)
                    rows[method]["timed_on"] = (
                        f"{SETTLE.integrator} dt = {SETTLE.dt:g}, Rayleigh {SETTLE.rayleigh}"
                    )
                if method == "nnwarp" and choice is not None:
                    rows[method]["choice"] = choice.as_dict()
                reference = final[method] if reference is None else reference
                if method == "full" and store is not None:
                    store.save(rows["full"], final["full"])
                if on_row is not None:
                    on_row(_result(mesh, anchors, config, rows, stability))
                if progress is not None:
                    r = rows[method]
                    progress(
                        f"{method}: static error {100 * r['mean_error']:.2f}%,"
                        f" {r['solve_s']:.2f} s to solve, {r['ms_per_frame']:.2f} ms/frame"
                    )
                continue
            us, seconds, residuals = simulate(sim, forces, config.frames, check)
            if reference is None:
                reference = us
            errors = np.array([relative_l2(u, r) for u, r in zip(us, reference, strict=True)])
            steps = np.array([r.relative for r in residuals])
            rows[method] = {
                "mean_error": float(errors.mean()),
                "final_error": float(errors[-1]),
                "max_error": float(errors.max()),
                "errors": errors.tolist(),
                "ms_per_frame": 1e3 * float(np.median(seconds)),
                "setup_s": setup_s,
                "max_displacement": float(np.linalg.norm(us[-1], axis=1).max()),
                "residual": float(steps.mean()),
                "residual_max": float(steps.max()),
                "inverted": int(max(r.inverted for r in residuals)),
                "min_j": float(min(r.min_j for r in residuals)),
            }
            if method == "nnwarp" and choice is not None:
                rows[method]["choice"] = choice.as_dict()
            if row_net_name is not None:
                rows[method]["net"] = row_net_name
            final[method] = us[-1]
            if method == "full" and store is not None:
                store.save(rows["full"], np.asarray(us))
            if on_row is not None:
                on_row(_result(mesh, anchors, config, rows, stability))
            if progress is not None:
                r = rows[method]
                progress(
                    f"{method}: mean error {100 * r['mean_error']:.2f}%, final"
                    f" {100 * r['final_error']:.2f}%, {r['ms_per_frame']:.2f} ms/frame"
                )
        finally:
            sim.close()
    out = _result(mesh, anchors, config, rows, stability)
    out["final"] = {m: final[m] for m in out["methods"]}
    return out


def _result(
    mesh: TetMesh,
    anchors: np.ndarray,
    config: CompareConfig,
    rows: dict[str, dict],
    stability: object | None,
) -> dict:
    """`run_comparison`'s result of the methods in ``rows`` (in the registry's order),
    without the final displacements."""
    ordered = {m: rows[m] for m in [*REGISTRY, SUBSTRUCTURED] if m in rows}
    out = {
        "mesh": {"name": mesh.name, "nodes": mesh.n_nodes, "tets": mesh.n_tets},
        "anchors": int(len(anchors)),
        "config": asdict(config),
        "methods": ordered,
        "summary": summary(ordered),
    }
    if stability is not None:
        out["stability"] = stability.as_dict()
    return out


def _choose(
    mesh: TetMesh,
    anchors: np.ndarray,
    config: CompareConfig,
    setup: Setup,
    forces: np.ndarray,
    substructured: bool,
    progress: Callable[[str], None] | None,
) -> tuple[Choice, dict[str, object]]:
    """The ``net="auto"`` choice of a comparison (`nnwarp.evaluate.choice`) and its
    full-space nets by name; the substructured candidate is in a static comparison with
    domains only."""
    nets = candidate_nets(config.material)
    domains = None
    if config.static and substructured and config.domains is None:
        raise ParameterError("the substructured row needs domains (--domains FILE|auto)")
    spec = config.domains or config.choice_domains
    if config.static and spec is not None:
        domains = comparison_domains(mesh, anchors, spec, config.workers)
    choice = choose_static(
        setup,
        forces,
        nets,
        domains,
        config.choose_by,
        config.net_dtype,
        config.workers,
        progress=progress,
    )
    if progress is not None:
        progress(choice.reason)
    return choice, nets


def _chosen_pose(
    choice: Choice,
    method: str,
    sim: Simulator,
    forces: np.ndarray,
    config: CompareConfig,
    refiner: Callable[[], Simulator],
) -> tuple[np.ndarray, bool, float] | None:
    """The static pose a choice already computed for a row (None: the row solves it):
    the nnwarp row's is the chosen candidate's (refined when ``config.refine`` from the
    lowest-energy of every candidate's, the force-rotated and the linear pose, by the
    row's NNWarp simulator or, for a chosen substructured pose, one that `refiner`
    builds), the substructured row's its candidate's."""
    name = choice.name if method == "nnwarp" else SUBSTRUCTURED
    c = choice.candidates.get(name)
    if c is None or c.failed:
        return None
    if method == "nnwarp" and config.refine:
        t0 = time.perf_counter()
        full_space = sim if hasattr(sim, "refine_static") else refiner()
        starts = {k: v.u for k, v in choice.candidates.items() if not v.failed}
        starts.update(full_space.static_starts(forces, choice.rotated))  # rotated, linear
        u = full_space.refine_static(starts, forces, config.refine)
        if full_space is not sim:
            sim.last_refine = full_space.last_refine  # the row reports the refinement
            full_space.close()
        return u, c.converged, c.seconds + time.perf_counter() - t0
    return c.u, c.converged, c.seconds


def summary(rows: dict[str, dict]) -> dict[str, float | str | None]:
    """NNWarp's error against the best warping baseline and its frame time against linear.

    Returns
    -------
    dict with "best_baseline" (name or None), "error_ratio" (NNWarp mean error / best
    baseline's), "corotational_error_ratio" (NNWarp mean error / co-rotational FEM's),
    "time_ratio" (NNWarp ms per frame / linear's); None where a method is missing.
    """
    base = {m: rows[m]["mean_error"] for m in warping_baselines() if m in rows}
    out: dict[str, float | str | None] = {
        "best_baseline": None,
        "error_ratio": None,
        "corotational_error_ratio": None,
        "time_ratio": None,
    }
    if "nnwarp" in rows and "corotational" in rows and rows["corotational"]["mean_error"] > 0:
        ratio = rows["nnwarp"]["mean_error"] / rows["corotational"]["mean_error"]
        out["corotational_error_ratio"] = ratio
    if base:
        best = min(base, key=base.get)
        out["best_baseline"] = best
        if "nnwarp" in rows and base[best] > 0:
            out["error_ratio"] = rows["nnwarp"]["mean_error"] / base[best]
    if "nnwarp" in rows and "linear" in rows and rows["linear"]["ms_per_frame"] > 0:
        out["time_ratio"] = rows["nnwarp"]["ms_per_frame"] / rows["linear"]["ms_per_frame"]
    return out


def to_json(result: dict) -> dict:
    """The result without its numpy arrays (the final displacements)."""
    return {k: v for k, v in result.items() if k != "final"}


def _label(method: str, config: dict, row: dict | None = None) -> str:
    """A method's table label; NNWarp's says when it is refined, its dynamics fix when
    that is not the default ("+ no fix": the paper's NNWarp), and what it chose."""
    if method == "nnwarp" and row is not None and "choice" in row:
        plain = _label(method, config)
        return f"{plain} (auto: {row['choice']['chosen']})"
    if row is not None and "net" in row:  # the substructured candidate's, under --net auto
        return f"{_label(method, config)} ({row['net']} net)"
    fix = resolve_fix(config.get("dynamics_fix", "none"))
    if method == SUBSTRUCTURED and (config.get("refine") or fix != DEFAULT_FIX):
        # (it takes neither, as a scene refuses them: the row read as refined)
        unused = ["unrefined"] if config.get("refine") else []
        unused += [] if fix == DEFAULT_FIX else [f"no {fix} fix"]
        return f"{method_label(method)} ({', '.join(unused)})"
    # NNWarp's default fix is NNWarp; another fix, or none (the paper's NNWarp), is named
    if method == "nnwarp" and (config.get("refine") or fix != DEFAULT_FIX):
        label = f"NNWarp refined ({config['refine']} it.)" if config.get("refine") else "NNWarp"
        if fix == DEFAULT_FIX:
            return label
        return f"{label} + {'no fix' if fix == 'none' else fix}"
    return method_label(method)


def markdown_table(result: dict) -> str:
    """The comparison as a Markdown table plus the summary line; one stopped midway
    (``result["interrupted"]``, or its ``result["error"]``) says so above the table."""
    mesh = result["mesh"]
    cfg = result["config"]
    net = f"NNWarp's net {cfg['net_label']} ({cfg['net_dtype']}), " if "net_label" in cfg else ""
    head = (
        f"**{mesh['name']}** ({mesh['nodes']} nodes, {mesh['tets']} tets), {cfg['material']},"
        f" E = {cfg['young']:g}, nu = {cfg['poisson']:g}, {net}"
    )
    if cfg.get("static"):
        lines = [
            head + "static equilibrium under the load; ms / frame: median of"
            f" {cfg['timing_frames']} {cfg['integrator']} frames of dt = {cfg['dt']:g}"
            " from rest",
            "",
            "| method | rel. L2 error | residual | J < 0.1 | max abs(u) | solve s | ms / frame"
            " | setup s |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for m, r in result["methods"].items():
            note = "" if r["converged"] else " (fixed point not converged)"
            lines.append(
                f"| {_label(m, cfg, r)} | {100 * r['mean_error']:.2f}%{note} |"
                f" {r['residual']:.3g} | {r['inverted']} | {r['max_displacement']:.3f} |"
                f" {r['solve_s']:.3f} |"
                f" {r['ms_per_frame']:.2f} | {r['setup_s']:.3f} |"
            )
    else:
        lines = [
            head + f"{cfg['integrator']} dt = {cfg['dt']:g}, Rayleigh {tuple(cfg['rayleigh'])}"
            f" ({cfg.get('damping', 'rest')} stiffness in full and co-rotational FEM),"
            f" {cfg['frames']} frames",
            "",
            "| method | mean rel. L2 error | final-frame error | max error | mean step residual"
            " | J < 0.1 | ms / frame | setup s |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for m, r in result["methods"].items():
            lines.append(
                f"| {_label(m, cfg, r)} | {100 * r['mean_error']:.2f}% |"
                f" {100 * r['final_error']:.2f}% | {100 * r['max_error']:.2f}% |"
                f" {r['residual']:.3g} | {r['inverted']} | {r['ms_per_frame']:.2f} |"
                f" {r['setup_s']:.3f} |"
            )
    if result.get("interrupted"):
        lines = ["**Interrupted**: only the methods in the table finished.", "", *lines]
    elif result.get("error"):
        why = f"**Stopped by an error** ({result['error']})"
        lines = [f"{why}: only the methods in the table finished.", "", *lines]
    s = result["summary"]
    stability = result.get("stability")
    if stability is not None:
        lines += ["", f"Buckling check: {stability['line']}"]
    choice = result["methods"].get("nnwarp", {}).get("choice")
    if choice is not None:
        lines += ["", f"NNWarp auto: {choice['reason']}"]
    settled = [m for m, r in result["methods"].items() if "timed_on" in r]
    if settled:  # (the head named the comparison's stepping for every row)
        which = ", ".join(_label(m, cfg, result["methods"][m]) for m in settled)
        timed = result["methods"][settled[0]]["timed_on"]
        lines += ["", f"{which}: ms / frame of the frames that settle it ({timed})"]
    parts = []
    if s["error_ratio"] is not None:
        parts.append(
            f"NNWarp error / best warping baseline ({method_label(s['best_baseline'])}):"
            f" {s['error_ratio']:.2f} (goal <= 0.33)"
        )
    if s["corotational_error_ratio"] is not None:
        parts.append(f"NNWarp error / co-rotational FEM: {s['corotational_error_ratio']:.2f}")
    if s["time_ratio"] is not None:
        parts.append(f"NNWarp frame time / linear: {s['time_ratio']:.2f} (goal <= 2)")
    if parts:
        lines += ["", "; ".join(parts)]
    return "\n".join(lines)


def plot_errors(result: dict, path: str | Path) -> Path:
    """Bar chart (PNG) of each method's mean and final-frame error against full FEM."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = {m: r for m, r in result["methods"].items() if m != "full"}
    if not rows:
        raise ParameterError("plot_errors: no method besides full FEM to plot")
    names = list(rows)
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(1.4 * len(names) + 2.5, 4.0))
    if result["config"].get("static"):
        ax.bar(x, [100 * rows[m]["mean_error"] for m in names], 0.6, label="equilibrium")
    else:
        mean = [100 * rows[m]["mean_error"] for m in names]
        ax.bar(x - 0.2, mean, 0.4, label="mean over frames")
        ax.bar(x + 0.2, [100 * rows[m]["final_error"] for m in names], 0.4, label="final frame")
    ax.set_xticks(x, [method_label(m) for m in names], rotation=20, ha="right")
    ax.set_ylabel("relative L2 error vs full FEM (%)")
    ax.set_title(f"{result['mesh']['name']}: error against full FEM")
    ax.legend()
    fig.tight_layout()
    path = Path(path)
    atomic_write_with(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110))
    plt.close(fig)
    return path


def render_final(mesh: TetMesh, result: dict, path: str | Path) -> Path:
    """Side-by-side renders of every method's last frame (PNG)."""
    from nnwarp.evaluate.render import render_comparison

    panels = {method_label(m): u for m, u in result["final"].items()}
    what = "equilibrium" if result["config"].get("static") else "last frame"
    return render_comparison(mesh, panels, path, title=f"{mesh.name}: {what}")


OUTPUT_FILES = ("compare.md", "errors.png", "frames.png")
"""What `write_outputs` writes under ``nnwarp compare --out`` (with the kept reference,
`nnwarp.evaluate.reference_store`)."""


def write_outputs(mesh: TetMesh, result: dict, out: str | Path) -> list[Path]:
    """Write ``compare.md``, ``errors.png`` and ``frames.png`` under a folder.

    Of a comparison stopped midway (``result["interrupted"]`` or ``result["error"]``,
    the methods finished so far, without their final displacements) the table, marked
    so, and the bar chart once a method besides full FEM has finished; no renders
    (``frames.png``). Returns the paths written."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    table = out / "compare.md"
    atomic_write_bytes(table, (markdown_table(result) + "\n").encode())
    alone = set(result["methods"]) <= {"full"}  # no error to plot (--methods full: the
    # reference paid for once, which ended with an error and no --json)
    if result.get("interrupted") or result.get("error"):
        return [table] if alone else [table, plot_errors(result, out / "errors.png")]
    errors = [] if alone else [plot_errors(result, out / "errors.png")]
    return [table, *errors, render_final(mesh, result, out / "frames.png")]
