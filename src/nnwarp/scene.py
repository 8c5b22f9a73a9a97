"""Scenes: one simulation described in a TOML file (``nnwarp simulate SCENE.toml``).

A scene names a mesh and its anchors, a material, a method (NNWarp or a baseline), an
integrator, the external forces and the output; `docs/scenes.md` lists every key. A
scene is plain frozen data (`Scene`): `Scene.from_toml` parses and checks a file,
`build_simulator` turns it into a simulator and its nodal forces, and `run_scene` steps
it, writing a VTU per frame with a PVD index through `nnwarp.sim.recording.FrameWriter`
and, optionally, a GIF (`nnwarp.render.offscreen.render_gif`).

Relative paths inside a scene file (mesh, anchors, net, output folder) are taken
relative to the file's folder, so a scene runs the same from any working directory.
"""

from __future__ import annotations

import time
import tomllib
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nnwarp.errors import NNWarpError, ParameterError, SimulationError
from nnwarp.mesh.generate import BEAM_KINDS
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.sim.forces import CircularField, DirectionalField, ForceField, Gravity, PointForces
from nnwarp.sim.state import State

METHOD_NAMES = ("nnwarp", "linear", "full", "corotational", "modal", "rotation-strain")
"""Simulators a scene can run (see `nnwarp.evaluate.compare.build_simulator`)."""

ON_RESIDUAL = ("warn", "refine", "stop")
"""What `run_scene` does with a frame whose residual exceeds ``[method] max_residual``."""

FORCE_KEYS: dict[str, tuple[str, ...]] = {
    "gravity": ("type", "g"),
    "directional": ("type", "direction", "magnitude"),
    "circular": ("type", "center", "axis", "magnitude"),
    "point": ("type", "nodes", "near", "k", "force"),
}
"""Keys allowed in each ``[[forces]]`` entry, by its ``type``."""


@dataclass(frozen=True)
class MeshSpec:
    """``[mesh]``: a mesh file or a generated beam, and its anchors.

    Parameters
    ----------
    path : tet mesh file (TetGen basename, .veg, .msh, .vtu, ...), or None for a generator.
    generator : "beam" (the box training beam) or a `BEAM_KINDS` name; used when path is None.
    resolution : (3,) stem cells of a generated beam.
    anchors : anchor DOF file (authors' format) or a predicate like "x > 2.9"; None: the
        ``<mesh>.constraint.txt`` beside a mesh file, or a beam's +x end.
    domains : substructuring domains for the NNWarp method: a ``*.domains.txt`` file
        (authors' format), "auto" (CoACD convex decomposition) or "generator" (a
        generated beam shape's own parts); None: no substructuring.
    workers : processes the substructured domains are stepped in, 1 or 2 (two groups at
        once, `SubstructuredSimulator`); only with ``domains``.
    """

    path: str | None = None
    generator: str = "beam"
    resolution: tuple[int, int, int] = (24, 4, 4)
    anchors: str | None = None
    domains: str | None = None
    workers: int = 1


@dataclass(frozen=True)
class MaterialSpec:
    """``[material]``: model (of full FEM and of NNWarp's shipped net), Young's modulus
    (Pa), Poisson's ratio, density (kg/m^3)."""

    model: str = "neo-hookean"
    young: float = 5e3
    poisson: float = 0.3
    density: float = 1.0


@dataclass(frozen=True)
class MethodSpec:
    """``[method]``: simulator name (`METHOD_NAMES`), NNWarp's net ("shipped" or a
    ``.npz`` path), and the physics check of every frame (`nnwarp.sim.residual`).

    Parameters
    ----------
    name, net : the simulator and NNWarp's net.
    refine : quasi-Newton iterations refining each NNWarp step toward the material's
        solution (0: none; `nnwarp.sim.refine`).
    max_residual : relative step residual above which `on_residual` acts (None: never).
    on_residual : "warn" (count and warn once), "refine" (refine that NNWarp step by
        ``refine`` iterations, at least 10, before it is written) or "stop" (end the run,
        exit 1).
    """

    name: str = "nnwarp"
    net: str = "shipped"
    refine: int = 0
    max_residual: float | None = None
    on_residual: str = "warn"


@dataclass(frozen=True)
class IntegratorSpec:
    """``[integrator]``: "implicit-euler" or "newmark", time step (s), Rayleigh (alpha, beta)."""

    name: str = "implicit-euler"
    dt: float = 0.01
    rayleigh: tuple[float, float] = (4.0, 0.01)


@dataclass(frozen=True)
class ForceSpec:
    """One ``[[forces]]`` entry: its ``type`` (a `FORCE_KEYS` key) and its other keys."""

    type: str = "gravity"
    params: dict[str, Any] = field(default_factory=dict)

    def to_field(self, mesh: TetMesh, density: float) -> ForceField:
        """The force field on a mesh; gravity uses the material density."""
        p = self.params
        if self.type == "gravity":
            return Gravity(tuple(p.get("g", (0.0, -9.81, 0.0))), density)
        if self.type == "directional":
            return DirectionalField(tuple(p["direction"]), float(p.get("magnitude", 1.0)))
        if self.type == "circular":
            c, _ = mesh.bounding_sphere
            center = tuple(p.get("center", c.tolist()))
            return CircularField(center, tuple(p["axis"]), float(p.get("magnitude", 1.0)))
        if "nodes" in p:  # in the mesh file's numbering
            nodes = mesh.from_file_nodes(p["nodes"], "[[forces]] point nodes")
        else:
            from nnwarp.mesh.anchors import anchors_nearest

            nodes = anchors_nearest(mesh, np.asarray(p["near"], dtype=float), int(p.get("k", 1)))
        return PointForces(nodes, np.asarray(p["force"], dtype=np.float64))


@dataclass(frozen=True)
class OutputSpec:
    """``[output]``: folder, number of frames (time steps), GIF or not, file stem."""

    folder: str = "out/scene"
    frames: int = 100
    gif: bool = False
    name: str = "frame"


@dataclass(frozen=True)
class Scene:
    """A whole simulation set-up; every part has defaults (the beam under gravity).

    Parameters
    ----------
    mesh, material, method, integrator, output : the scene's tables.
    forces : the ``[[forces]]`` entries; default gravity alone.
    source : the TOML file it came from (relative paths are resolved from its folder).
    """

    mesh: MeshSpec = MeshSpec()
    material: MaterialSpec = MaterialSpec()
    method: MethodSpec = MethodSpec()
    integrator: IntegratorSpec = IntegratorSpec()
    forces: tuple[ForceSpec, ...] = (ForceSpec(),)
    output: OutputSpec = OutputSpec()
    source: Path | None = None

    @staticmethod
    def from_toml(path: str | Path) -> Scene:
        """Parse and check a scene file.

        Raises
        ------
        ParameterError
            On a TOML syntax error, an unknown table or key, or a bad value; the message
            names the file and the key (e.g. ``scene.toml: [material] young: ...``).
        """
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise ParameterError(f"{path}: scene file not found") from None
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            raise ParameterError(f"{path}: not a valid TOML scene: {exc}") from None
        return Scene.from_dict(data, path)

    @staticmethod
    def from_dict(data: dict[str, Any], source: Path | None = None) -> Scene:
        """A scene from parsed TOML data (see `from_toml`)."""
        where = f"{source}: " if source is not None else ""
        _keys(data, ("mesh", "material", "method", "integrator", "forces", "output"), where, "")
        for table in ("mesh", "material", "method", "integrator", "output"):
            if table in data and not isinstance(data[table], dict):
                raise ParameterError(f"{where}[{table}] must be a table")
        return Scene(
            mesh=_mesh(data.get("mesh", {}), where),
            material=_material(data.get("material", {}), where),
            method=_method(data.get("method", {}), where),
            integrator=_integrator(data.get("integrator", {}), where),
            forces=_forces(data.get("forces", [{"type": "gravity"}]), where),
            output=_output(data.get("output", {}), where),
            source=source,
        )

    def with_overrides(self, **values: Any) -> Scene:
        """A copy with command-line values replacing the file's.

        Parameters
        ----------
        values : any of mesh, anchors, resolution (mesh); material, young, poisson,
            density; method, net; integrator, dt, rayleigh; folder, frames, gif (output).
            ``mesh`` is a file or a beam generator name. The values are checked as in a file.
        """
        tables = {
            "mesh": ("path", "anchors", "resolution", "domains", "workers"),
            "material": ("model", "young", "poisson", "density"),
            "method": ("name", "net", "refine", "max_residual", "on_residual"),
            "integrator": ("name", "dt", "rayleigh"),
            "output": ("folder", "frames", "gif"),
        }
        alias = {
            "mesh": ("mesh", "path"),
            "material": ("material", "model"),
            "method": ("method", "name"),
            "integrator": ("integrator", "name"),
        }
        data = self.to_dict()
        for key, value in values.items():
            if value is None:
                continue
            table, name = alias.get(key, (None, key))
            if table is None:
                table = next((t for t, ks in tables.items() if key in ks), None)
                if table is None:
                    raise ParameterError(f"unknown scene setting {key!r}")
            if table == "mesh" and name == "path":
                data["mesh"].pop("path", None)
                data["mesh"].pop("generator", None)
                kind = "box" if value == "beam" else value
                if kind in BEAM_KINDS:
                    data["mesh"]["generator"] = value
                else:
                    data["mesh"]["path"] = str(Path(value).resolve())
                continue
            # Paths given on the command line are relative to the working directory.
            is_file = name in ("anchors", "domains") and Path(value).is_file()
            if name == "folder" or is_file or (name == "net" and value != "shipped"):
                value = str(Path(value).resolve())
            data[table][name] = value
        return Scene.from_dict(data, self.source)

    def to_dict(self) -> dict[str, Any]:
        """The scene as TOML-like data (None entries left out)."""

        def clean(d: dict[str, Any]) -> dict[str, Any]:
            out = {k: v for k, v in d.items() if v is not None}
            return {k: list(v) if isinstance(v, tuple) else v for k, v in out.items()}

        m = self.mesh
        mesh = clean({"anchors": m.anchors, "resolution": m.resolution, "domains": m.domains})
        if m.workers != 1:
            mesh["workers"] = m.workers
        mesh.update({"path": m.path} if m.path is not None else {"generator": m.generator})
        return {
            "mesh": mesh,
            "material": clean(vars(self.material).copy()),
            "method": clean(vars(self.method).copy()),
            "integrator": clean(vars(self.integrator).copy()),
            "forces": [{"type": f.type, **f.params} for f in self.forces],
            "output": clean(vars(self.output).copy()),
        }

    def resolve(self, path: str) -> str:
        """A path of the scene, relative to the scene file's folder when it is relative."""
        p = Path(path).expanduser()
        if p.is_absolute() or self.source is None:
            return str(p)
        return str(self.source.parent / p)


# --------------------------------------------------------------------------------------
# checking values
# --------------------------------------------------------------------------------------


def _keys(d: dict[str, Any], allowed: tuple[str, ...], where: str, table: str) -> None:
    bad = [k for k in d if k not in allowed]
    if bad:
        prefix = f"{where}{table} " if table else where
        raise ParameterError(f"{prefix}unknown key {bad[0]!r}; allowed: {', '.join(allowed)}")


def _str(d: dict[str, Any], key: str, default: str, where: str) -> str:
    v = d.get(key, default)
    if not isinstance(v, str) or not v.strip():
        raise ParameterError(f"{where}{key} must be a non-empty string, got {v!r}")
    return v


def _number(
    d: dict[str, Any], key: str, default: float, where: str, positive: bool = False
) -> float:
    v = d.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v):
        raise ParameterError(f"{where}{key} must be a finite number, got {v!r}")
    if positive and not v > 0:
        raise ParameterError(f"{where}{key} must be positive, got {v!r}")
    return float(v)


def _vector(v: Any, n: int, where: str, key: str, integer: bool = False) -> tuple:
    kind = int if integer else int | float
    ok = isinstance(v, list | tuple) and len(v) == n
    ok = ok and all(isinstance(x, kind) and not isinstance(x, bool) for x in v)
    if not ok or not np.all(np.isfinite(np.asarray(v, dtype=float))):
        what = "integers" if integer else "numbers"
        raise ParameterError(f"{where}{key} must be a list of {n} {what}, got {v!r}")
    return tuple(int(x) for x in v) if integer else tuple(float(x) for x in v)


def _mesh(d: dict[str, Any], where: str) -> MeshSpec:
    w = f"{where}[mesh] "
    _keys(d, ("path", "generator", "resolution", "anchors", "domains", "workers"), where, "[mesh]")
    if "path" in d and "generator" in d:
        raise ParameterError(f"{w}give either path or generator, not both")
    path = _str(d, "path", "", w) if "path" in d else None
    generator = _str(d, "generator", "beam", w)
    if ("box" if generator == "beam" else generator) not in BEAM_KINDS:
        raise ParameterError(
            f"{w}generator must be 'beam' or one of {', '.join(BEAM_KINDS)}, got {generator!r}"
        )
    resolution = _vector(d.get("resolution", [24, 4, 4]), 3, w, "resolution", integer=True)
    if min(resolution) < 1:
        raise ParameterError(f"{w}resolution must be positive, got {list(resolution)}")
    anchors = _str(d, "anchors", "", w) if "anchors" in d else None
    domains = _str(d, "domains", "", w) if "domains" in d else None
    workers = d.get("workers", 1)
    if isinstance(workers, bool) or workers not in (1, 2):
        raise ParameterError(f"{w}workers must be 1 or 2, got {workers!r}")
    if workers == 2 and domains is None:
        raise ParameterError(f"{w}workers = 2 steps substructuring domains: give domains too")
    return MeshSpec(path, generator, resolution, anchors, domains, int(workers))


def _material(d: dict[str, Any], where: str) -> MaterialSpec:
    from nnwarp.fem.materials import material_by_name

    w = f"{where}[material] "
    _keys(d, ("model", "young", "poisson", "density"), where, "[material]")
    spec = MaterialSpec(
        model=_str(d, "model", MaterialSpec.model, w),
        young=_number(d, "young", MaterialSpec.young, w, positive=True),
        poisson=_number(d, "poisson", MaterialSpec.poisson, w),
        density=_number(d, "density", MaterialSpec.density, w, positive=True),
    )
    try:
        material_by_name(spec.model, spec.young, spec.poisson)
    except ParameterError as exc:
        raise ParameterError(f"{w}{exc}") from None
    return spec


def _method(d: dict[str, Any], where: str) -> MethodSpec:
    from nnwarp.evaluate.compare import parse_methods

    w = f"{where}[method] "
    _keys(d, ("name", "net", "refine", "max_residual", "on_residual"), where, "[method]")
    name = _str(d, "name", MethodSpec.name, w)
    try:
        (name,) = parse_methods(name)
    except (ParameterError, ValueError):
        raise ParameterError(
            f"{w}name must be one of {', '.join(METHOD_NAMES)}, got {name!r}"
        ) from None
    if name not in METHOD_NAMES:
        raise ParameterError(f"{w}name must be one of {', '.join(METHOD_NAMES)}, got {name!r}")
    refine = d.get("refine", 0)
    if isinstance(refine, bool) or not isinstance(refine, int) or refine < 0:
        raise ParameterError(f"{w}refine must be an integer >= 0, got {refine!r}")
    if refine and name != "nnwarp":
        raise ParameterError(f"{w}refine refines NNWarp's steps; the method is {name!r}")
    max_residual = None
    if "max_residual" in d:
        max_residual = _number(d, "max_residual", 1.0, w, positive=True)
    on_residual = _str(d, "on_residual", MethodSpec.on_residual, w)
    if on_residual not in ON_RESIDUAL:
        raise ParameterError(
            f"{w}on_residual must be one of {', '.join(ON_RESIDUAL)}, got {on_residual!r}"
        )
    if on_residual == "refine" and name != "nnwarp":
        raise ParameterError(f"{w}on_residual = 'refine' needs the nnwarp method, not {name!r}")
    return MethodSpec(name, _str(d, "net", MethodSpec.net, w), refine, max_residual, on_residual)


def _integrator(d: dict[str, Any], where: str) -> IntegratorSpec:
    from nnwarp.sim.integrators import integrator_by_name

    w = f"{where}[integrator] "
    _keys(d, ("name", "dt", "rayleigh"), where, "[integrator]")
    spec = IntegratorSpec(
        name=_str(d, "name", IntegratorSpec.name, w),
        dt=_number(d, "dt", IntegratorSpec.dt, w, positive=True),
        rayleigh=_vector(d.get("rayleigh", list(IntegratorSpec.rayleigh)), 2, w, "rayleigh"),
    )
    if min(spec.rayleigh) < 0:
        raise ParameterError(f"{w}rayleigh must be >= 0, got {list(spec.rayleigh)}")
    try:
        integrator_by_name(spec.name, spec.dt)
    except ParameterError as exc:
        raise ParameterError(f"{w}name: {exc}") from None
    return spec


def _forces(entries: Any, where: str) -> tuple[ForceSpec, ...]:
    if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
        raise ParameterError(f"{where}forces must be [[forces]] tables")
    out = []
    for i, e in enumerate(entries):
        w = f"{where}[[forces]] #{i + 1} "
        kind = e.get("type")
        if kind not in FORCE_KEYS:
            raise ParameterError(f"{w}type must be one of {', '.join(FORCE_KEYS)}, got {kind!r}")
        _keys(e, FORCE_KEYS[kind], where, f"[[forces]] #{i + 1} ({kind})")
        p: dict[str, Any] = {}
        if kind == "gravity":
            p["g"] = list(_vector(e.get("g", [0.0, -9.81, 0.0]), 3, w, "g"))
        elif kind == "directional":
            if "direction" not in e:
                raise ParameterError(f"{w}directional force needs direction = [x, y, z]")
            p["direction"] = list(_vector(e["direction"], 3, w, "direction"))
            p["magnitude"] = _number(e, "magnitude", 1.0, w)
        elif kind == "circular":
            if "axis" not in e:
                raise ParameterError(f"{w}circular force needs axis = [x, y, z]")
            p["axis"] = list(_vector(e["axis"], 3, w, "axis"))
            if "center" in e:
                p["center"] = list(_vector(e["center"], 3, w, "center"))
            p["magnitude"] = _number(e, "magnitude", 1.0, w)
        else:
            if ("nodes" in e) == ("near" in e):
                raise ParameterError(f"{w}point force needs nodes = [...] or near = [x, y, z]")
            if "nodes" in e:
                nodes = e["nodes"]
                if not isinstance(nodes, list) or not nodes:
                    raise ParameterError(f"{w}nodes must be a non-empty list of node indices")
                p["nodes"] = list(_vector(nodes, len(nodes), w, "nodes", integer=True))
            else:
                p["near"] = list(_vector(e["near"], 3, w, "near"))
                k = e.get("k", 1)
                if isinstance(k, bool) or not isinstance(k, int) or k < 1:
                    raise ParameterError(f"{w}k must be a positive integer, got {k!r}")
                p["k"] = k
            if "force" not in e:
                raise ParameterError(f"{w}point force needs force = [x, y, z]")
            p["force"] = list(_vector(e["force"], 3, w, "force"))
        out.append(ForceSpec(kind, p))
    return tuple(out)


def _output(d: dict[str, Any], where: str) -> OutputSpec:
    w = f"{where}[output] "
    _keys(d, ("folder", "frames", "gif", "name"), where, "[output]")
    frames = d.get("frames", OutputSpec.frames)
    if isinstance(frames, bool) or not isinstance(frames, int) or frames < 1:
        raise ParameterError(f"{w}frames must be a positive integer, got {frames!r}")
    gif = d.get("gif", False)
    if not isinstance(gif, bool):
        raise ParameterError(f"{w}gif must be true or false, got {gif!r}")
    return OutputSpec(
        folder=_str(d, "folder", OutputSpec.folder, w),
        frames=frames,
        gif=gif,
        name=_str(d, "name", OutputSpec.name, w),
    )


# --------------------------------------------------------------------------------------
# building and running
# --------------------------------------------------------------------------------------


@dataclass
class SceneSetup:
    """A built scene.

    Attributes
    ----------
    scene : the scene.
    mesh : rest mesh.
    anchors : (k,) anchored node indices.
    simulator : object with ``init_state()`` and ``step(state, forces)``.
    forces : (n,3) constant external nodal forces.
    setup_seconds : wall time of building the simulator (factorizations included).
    """

    scene: Scene
    mesh: TetMesh
    anchors: np.ndarray
    simulator: Any
    forces: np.ndarray
    setup_seconds: float


def load_scene_mesh(scene: Scene) -> tuple[TetMesh, np.ndarray]:
    """The scene's rest mesh and (k,) anchor nodes."""
    from nnwarp.evaluate.compare import load_mesh

    m = scene.mesh
    spec = scene.resolve(m.path) if m.path is not None else m.generator
    anchors = m.anchors
    if anchors is not None and Path(scene.resolve(anchors)).is_file():
        anchors = scene.resolve(anchors)
    return load_mesh(spec, anchors, m.resolution)


def _nnwarp_field(fields: list[ForceField], total: np.ndarray) -> ForceField:
    """The field whose direction defines NNWarp's static features: the first body-force
    field, else the direction of the summed point forces, else gravity."""
    for f in fields:
        if isinstance(f, Gravity | DirectionalField | CircularField):
            return f
    s = total.sum(axis=0)
    if np.linalg.norm(s) > 0:
        return DirectionalField(tuple(float(c) for c in s))
    return Gravity()


def scene_domains(scene: Scene, mesh: TetMesh, anchors: np.ndarray):  # noqa: ANN201
    """The scene's substructuring `Domains` (``[mesh] domains``)."""
    from nnwarp.substructure.domains import Domains

    spec = scene.mesh.domains
    if spec == "auto":
        from nnwarp.substructure.decompose import decompose

        return Domains.from_labels(mesh, decompose(mesh, anchors=anchors), anchors)
    if spec == "generator":
        from nnwarp.mesh.generate import beam_shape_domains

        if scene.mesh.path is not None:
            raise ParameterError("[mesh] domains = 'generator' needs a generated beam shape")
        kind = "box" if scene.mesh.generator == "beam" else scene.mesh.generator
        return Domains.from_labels(mesh, beam_shape_domains(kind, scene.mesh.resolution), anchors)
    return Domains.from_file(mesh, scene.resolve(spec), anchors)


def _substructured(scene: Scene, mesh: TetMesh, anchors: np.ndarray, config, net):  # noqa: ANN001, ANN202
    from nnwarp.sim.integrators import integrator_by_name
    from nnwarp.substructure.simulate import SubstructuredSimulator

    return SubstructuredSimulator(
        mesh,
        anchors,
        scene_domains(scene, mesh, anchors),
        net,
        young=config.young,
        poisson=config.poisson,
        density=config.density,
        integrator=integrator_by_name(config.integrator, config.dt),
        rayleigh=config.rayleigh,
        workers=scene.mesh.workers,
    )


def build_simulator(scene: Scene) -> SceneSetup:
    """The scene's mesh, simulator and constant nodal forces.

    Returns
    -------
    SceneSetup; ``setup.simulator.step(state, setup.forces)`` advances one frame.
    """
    from nnwarp.evaluate.compare import CompareConfig
    from nnwarp.evaluate.compare import build_simulator as build_method
    from nnwarp.sim.forces import total_nodal_forces

    t0 = time.perf_counter()
    mesh, anchors = load_scene_mesh(scene)
    mat, integ = scene.material, scene.integrator
    fields = [f.to_field(mesh, mat.density) for f in scene.forces]
    forces = total_nodal_forces(fields, mesh.X, mesh.node_volumes)
    config = CompareConfig(
        material=mat.model,
        young=mat.young,
        poisson=mat.poisson,
        density=mat.density,
        rayleigh=integ.rayleigh,
        integrator=integ.name,
        dt=integ.dt,
        net_dtype="float64",  # a scene's NNWarp evaluates its net exactly
        refine=scene.method.refine,
    )
    net = None
    if scene.method.name == "nnwarp":
        from nnwarp.nn.netfile import load_net
        from nnwarp.nn.nets import load_shipped_net

        net_spec = scene.method.net
        net = (
            load_shipped_net(mat.model)
            if net_spec == "shipped"
            else load_net(scene.resolve(net_spec), expect_material=mat.model)
        )
    if scene.mesh.domains is not None:
        if scene.method.name != "nnwarp":
            raise ParameterError(
                f"[mesh] domains: substructuring runs the nnwarp method, not {scene.method.name!r}"
            )
        sim = _substructured(scene, mesh, anchors, config, net)
    else:
        sim = build_method(scene.method.name, mesh, anchors, config, net)
    if scene.method.name == "nnwarp":
        sim.set_field(_nnwarp_field(fields, forces))
    return SceneSetup(scene, mesh, anchors, sim, forces, time.perf_counter() - t0)


@dataclass
class SceneResult:
    """What `run_scene` wrote.

    Attributes
    ----------
    pvd : the PVD index of the VTU frames.
    frames : number of frames written.
    gif : the GIF, when one was asked for and written.
    seconds : wall time of stepping (setup and writing included).
    stopped : None when all frames ran, else why it stopped early.
    residuals : each written frame's relative step residual under the material
        (`nnwarp.sim.residual`; empty for a substructured run, which has no check yet).
    inverted : each written frame's number of elements with det F < 0.1.
    over_threshold : frames whose residual exceeded ``[method] max_residual`` (before
        any refinement).
    """

    pvd: Path
    frames: int
    gif: Path | None
    seconds: float
    stopped: str | None = None
    residuals: list[float] = field(default_factory=list)
    inverted: list[int] = field(default_factory=list)
    over_threshold: int = 0

    def summary(self) -> dict[str, Any]:
        """The run's figures, for JSON and the command line."""
        out: dict[str, Any] = {
            "pvd": str(self.pvd),
            "frames": self.frames,
            "seconds": self.seconds,
            "stopped": self.stopped,
        }
        if self.residuals:
            worst = int(np.argmax(self.residuals))
            out.update(
                residual_max=float(self.residuals[worst]),
                residual_max_frame=worst,
                residual_mean=float(np.mean(self.residuals)),
                inverted_max=int(max(self.inverted)),
                over_threshold=self.over_threshold,
                residuals=[float(r) for r in self.residuals],
                inverted=[int(i) for i in self.inverted],
            )
        return out


def _size(mesh: TetMesh) -> float:
    """The diagonal of a mesh's rest bounding box."""
    return float(np.linalg.norm(mesh.X.max(axis=0) - mesh.X.min(axis=0)))


def run_scene(scene: Scene, progress: bool = True) -> SceneResult:
    """Simulate a scene: VTU frames with a PVD index, and a GIF when ``output.gif``.

    Frames are written as they are computed (atomically), so an interrupted or failed
    run keeps every finished frame. A step that fails `run_simulation`'s checks
    (`nnwarp.sim.run.BlowUpGuard`: a state that is not finite, runaway kinetic energy,
    a displacement beyond 10 x the model's bounding-box diagonal) or that raises an
    nnwarp error (e.g. Newton failing in full FEM) ends the run early; the reason is in
    `SceneResult.stopped`.

    Parameters
    ----------
    scene : the scene.
    progress : show a tqdm progress bar on stderr.

    Returns
    -------
    SceneResult.
    """
    from tqdm.auto import tqdm

    from nnwarp.fem.materials import material_by_name
    from nnwarp.sim.recording import FrameWriter
    from nnwarp.files import prepare_output_folder
    from nnwarp.sim.refine import RefineOptions
    from nnwarp.sim.residual import physics_check
    from nnwarp.sim.run import BlowUpGuard

    t0 = time.perf_counter()
    out = scene.output
    folder = prepare_output_folder(scene.resolve(out.folder), "[output] folder (--out)")
    setup = build_simulator(scene)
    writer = FrameWriter(setup.mesh, folder, name=out.name)
    sim, f = setup.simulator, setup.forces
    # A GIF holds at most ~100 frames: every `stride`-th one.
    stride = max(1, int(np.ceil(out.frames / 100)))
    kept: list[np.ndarray] = []
    state = sim.init_state()
    guard = BlowUpGuard(sim, state, size=_size(setup.mesh))  # run_simulation's checks
    stopped = None
    method = scene.method
    mat = scene.material
    check = None
    if scene.mesh.domains is None:  # the substructured simulator has no check yet
        try:
            check = physics_check(sim, material_by_name(mat.model, mat.young, mat.poisson))
        except ParameterError:  # a simulator without the check's set-up (the torch step)
            check = None
    residuals: list[float] = []
    inverted: list[int] = []
    over = 0
    fallback = RefineOptions(iterations=max(method.refine, 10))
    bar = tqdm(
        range(out.frames), desc=f"{scene.method.name} {setup.mesh.name}", disable=not progress
    )
    for k in bar:
        try:
            new = sim.step(state, f)
            guard.check(k, state, f, new)
        except SimulationError as exc:  # frame k (0-based) is the k-th file
            stopped = f"{exc} ({k} frame(s) written before it)"
            break
        except NNWarpError as exc:
            stopped = f"step {k + 1} failed: {exc}"
            break
        extra = {}
        if check is not None:
            r = check.step(state, new.u, f)
            if method.max_residual is not None and r.relative > method.max_residual:
                over += 1
                if method.on_residual == "stop":
                    stopped = (
                        f"frame {k}: relative residual {r.relative:.3g} exceeds [method]"
                        f" max_residual = {method.max_residual:g} ({k} frame(s) written before it)"
                    )
                    break
                if method.on_residual == "refine":
                    dt = scene.integrator.dt
                    starts = {"nnwarp": new.u, "predictor": state.u + dt * state.v}
                    u, _ = sim.refiner.step(state, starts, f, fallback)
                    new = State(u, (u - state.u) / dt, new.acc, new.time, new.aux)
                    r = check.step(state, new.u, f)
                elif over == 1:
                    warnings.warn(
                        f"frame {k}: relative residual {r.relative:.3g} exceeds [method]"
                        f" max_residual = {method.max_residual:g}; the pose is far from the"
                        " material's equilibrium (later frames are counted, not warned)",
                        stacklevel=2,
                    )
            residuals.append(r.relative)
            inverted.append(r.inverted)
            extra["residual"] = r.nodal
        state = new
        if "u_linear" in state.aux:
            extra["linear_displacement"] = state.aux["u_linear"]
        writer.write(state.time, state.u, **extra)
        if out.gif and k % stride == stride - 1:
            kept.append(state.u)
    bar.close()
    if not writer.entries:  # an index listing no frame, so the PVD named below exists
        writer._write_pvd()
    if hasattr(sim, "close"):  # a substructured run's worker process
        sim.close()
    gif = None
    if out.gif and kept:
        from nnwarp.render.offscreen import render_gif

        gif = render_gif(
            setup.mesh,
            kept,
            folder / f"{out.name}.gif",
            fps=min(20.0, 1.0 / (scene.integrator.dt * stride)),
            title=f"{scene.method.name}: {setup.mesh.name}",
        )
    return SceneResult(
        writer.pvd_path,
        len(writer.entries),
        gif,
        time.perf_counter() - t0,
        stopped,
        residuals,
        inverted,
        over,
    )
