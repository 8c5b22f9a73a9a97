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

import math
import time
import tomllib
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from nnwarp.contact.bodies import MultiBodyCheck, MultiBodySimulator, surface_distance
from nnwarp.contact.colliders import Collider, first_inside
from nnwarp.contact.simulator import ContactSimulator
from nnwarp.contact.tables import ColliderSpec, parse_colliders
from nnwarp.errors import NetFileError, NNWarpError, ParameterError, SimulationError, Terminated
from nnwarp.fem.loads import (
    CircularField,
    DirectionalField,
    ForceField,
    Gravity,
    PointForces,
    Pressure,
    Traction,
    surface_faces,
)
from nnwarp.fem.materials import (
    check_body_force,
    check_density,
    check_force,
    check_gravity,
    check_traction,
    material_by_name,
)
from nnwarp.files import prepare_output_folder
from nnwarp.mesh.anchors import (
    anchors_nearest,
    component_dofs,
    constraint_nodes,
    constraints_from_file,
    parse_components,
    parse_predicate,
)
from nnwarp.mesh.generate import BEAM_KINDS, SPLITS, beam_shape_domains, quarter_annulus
from nnwarp.mesh.io import on_disk, read_mesh
from nnwarp.mesh.load import load_constrained, mesh_file
from nnwarp.mesh.shipped import present
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.nn.mlp import MLP
from nnwarp.nn.netfile import load_net
from nnwarp.nn.nets import SHIPPED, load_shipped_net, net_file, shipped_name
from nnwarp.render.offscreen import check_gif_writer
from nnwarp.sim import setup as defaults
from nnwarp.sim.dynamics_fix import AUTO, DYNAMICS_FIX_CHOICES
from nnwarp.sim.integrators import integrator_by_name
from nnwarp.sim.prescribed import Motion, Prescribed
from nnwarp.sim.recording import FrameWriter
from nnwarp.sim.refine import RefineOptions
from nnwarp.sim.registry import METHODS, build, parse_methods
from nnwarp.sim.residual import RESOLVED, setup_check
from nnwarp.sim.run import run_simulation
from nnwarp.sim.setup import Body, Setup, Stepping
from nnwarp.sim.simulator import BuildOptions, Simulator
from nnwarp.sim.state import State
from nnwarp.substructure.domains import Domains
from nnwarp.substructure.simulate import SubstructuredSimulator, build_substructured

METHOD_NAMES = tuple(METHODS)
"""The built-in simulators; a scene runs every method of `nnwarp.sim.registry.METHODS`."""

ON_RESIDUAL = ("warn", "refine", "stop")
"""What `run_scene` does with a frame whose residual exceeds ``[method] max_residual``."""

FORCE_KEYS: dict[str, tuple[str, ...]] = {
    "gravity": ("type", "g"),
    "directional": ("type", "direction", "magnitude"),
    "circular": ("type", "center", "axis", "magnitude"),
    "point": ("type", "nodes", "near", "k", "force"),
    "traction": ("type", "where", "traction"),
    "pressure": ("type", "where", "pressure"),
}
"""Keys allowed in each ``[[forces]]`` entry, by its ``type``."""

BODY_KEYS = ("name", "mesh", "material", "method", "offset", "forces", "friction")
"""Keys allowed in each ``[[bodies]]`` entry (``mesh``, ``material`` and ``method`` are
tables like the scene's own, whose keys they default to)."""

SCENE_ONLY = ("max_residual", "on_residual")
"""``[method]`` keys of the whole scene, refused in ``[bodies.method]``: the physics
check acts on the frames of all the bodies, combined (`MultiBodyCheck`)."""

CONSTRAINT_KEYS = ("where", "nodes", "components", "displacement", "rotation", "ramp")
"""Keys allowed in each ``[[constraints]]`` entry."""

ANNULUS = "quarter-annulus"
"""The ``[mesh] generator`` of a quarter of a thick-walled tube (`quarter_annulus`)."""


@dataclass(frozen=True)
class MeshSpec:
    """``[mesh]``: a mesh file or a generated beam, and its anchors.

    Parameters
    ----------
    path : tet mesh file (TetGen basename, .veg, .msh, .vtu, ...), or None for a generator.
    generator : "beam" (the box training beam), a `BEAM_KINDS` name, or
        "quarter-annulus" (`nnwarp.mesh.generate.quarter_annulus`, no default anchors);
        used when path is None.
    resolution : (3,) stem cells of a generated beam; cells along r, theta, z of the
        quarter annulus.
    radii : (inner, outer) radii of the quarter annulus.
    height : its thickness along z.
    anchors : anchor DOF file (authors' format) or a predicate like "x > 2.9"; None: the
        ``<mesh>.constraint.txt`` beside a mesh file, or a beam's +x end.
    domains : substructuring domains for the NNWarp method: a ``*.domains.txt`` file
        (authors' format), "auto" (CoACD convex decomposition) or "generator" (a
        generated beam shape's own parts); None: no substructuring.
    workers : processes the substructured domains are stepped in, 1 or 2 (two groups at
        once, `SubstructuredSimulator`); only with ``domains``.
    split : how a generated beam's grid cells are cut into tets: "kuhn" (default) or
        "mirrored" (symmetric about the beam's mid-planes, `nnwarp.mesh.generate.SPLITS`).
    """

    path: str | None = None
    generator: str = "beam"
    resolution: tuple[int, int, int] = (24, 4, 4)
    anchors: str | None = None
    domains: str | None = None
    workers: int = 1
    radii: tuple[float, float] = (1.0, 2.0)
    height: float = 0.1
    split: str = "kuhn"


@dataclass(frozen=True)
class ConstraintSpec:
    """One ``[[constraints]]`` entry: nodes (a predicate on rest positions, or node
    indices in the mesh file's numbering) whose chosen components are held at zero.

    Parameters
    ----------
    where : predicate like ``"x < 1e-9"`` (`nnwarp.mesh.anchors.parse_predicate`).
    nodes : node indices, instead of ``where``.
    components : the fixed components, ``"xyz"`` (default: the whole node), ``"x"``,
        ``"yz"``, ...
    motion : where the held components go instead of staying at zero (``displacement``,
        ``rotation``, ``ramp``: `nnwarp.sim.prescribed.Motion`); None: held at zero.
    """

    where: str | None = None
    nodes: tuple[int, ...] | None = None
    components: str = "xyz"
    motion: Motion | None = None


@dataclass(frozen=True)
class MaterialSpec:
    """``[material]``: model (of full FEM and of NNWarp's shipped net), Young's modulus
    (Pa), Poisson's ratio, density (kg/m^3)."""

    model: str = defaults.MATERIAL
    young: float = defaults.YOUNG
    poisson: float = defaults.POISSON
    density: float = defaults.DENSITY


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
    dynamics_fix : NNWarp's correction of its linear dynamics, a
        `nnwarp.sim.dynamics_fix.DYNAMICS_FIX_CHOICES` name: "auto" (default:
        "warp-energy-turn" on the CPU, none on a device or for substructured NNWarp and
        the other methods), "none" (the paper's NNWarp), "warp-energy", ... (a fix by
        name needs the nnwarp method, unsubstructured: docs/results.md, Dynamics).
    """

    name: str = "nnwarp"
    net: str = "shipped"
    refine: int = 0
    max_residual: float | None = None
    on_residual: str = "warn"
    dynamics_fix: str = AUTO


@dataclass(frozen=True)
class IntegratorSpec:
    """``[integrator]``: "implicit-euler" or "newmark", time step (s), Rayleigh (alpha, beta)."""

    name: str = defaults.INTEGRATOR
    dt: float = defaults.DT
    rayleigh: tuple[float, float] = defaults.RAYLEIGH


@dataclass(frozen=True)
class ForceSpec:
    """One ``[[forces]]`` entry: its ``type`` (a `FORCE_KEYS` key) and its other keys."""

    type: str = "gravity"
    params: dict[str, Any] = field(default_factory=dict)

    def to_field(self, mesh: TetMesh) -> ForceField:
        """The force field on a mesh; gravity takes the body's density (`Setup.forces`)."""
        p = self.params
        if self.type == "gravity":
            return Gravity(tuple(p.get("g", defaults.GRAVITY)))
        if self.type == "directional":
            return DirectionalField(tuple(p["direction"]), float(p.get("magnitude", 1.0)))
        if self.type == "circular":
            c, _ = mesh.bounding_sphere
            center = tuple(p.get("center", c.tolist()))
            return CircularField(center, tuple(p["axis"]), float(p.get("magnitude", 1.0)))
        if self.type == "traction":
            return Traction(p["where"], tuple(p["traction"]))
        if self.type == "pressure":
            return Pressure(p["where"], float(p["pressure"]))
        if "nodes" in p:  # in the mesh file's numbering
            nodes = mesh.from_file_nodes(p["nodes"], "[[forces]] point nodes")
        else:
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
class BodySpec:
    """One ``[[bodies]]`` entry: a body of a scene with several.

    Parameters
    ----------
    name : its name (messages, the combined mesh's parts).
    mesh, material, method : its tables; keys it does not give are the scene's.
    offset : (3,) translation of its rest mesh into the world; ``anchors`` predicates
        and the positions of its loads are taken in the world, after the offset.
    forces : its ``[[bodies.forces]]``; None: the scene's ``[[forces]]``.
    friction : its Coulomb mu against other bodies (a pair takes sqrt(mu_1 mu_2)).
    """

    name: str
    mesh: MeshSpec = MeshSpec()
    material: MaterialSpec = MaterialSpec()
    method: MethodSpec = MethodSpec()
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    forces: tuple[ForceSpec, ...] | None = None
    friction: float = 0.0


@dataclass(frozen=True)
class Scene:
    """A whole simulation set-up; every part has defaults (the beam under gravity).

    Parameters
    ----------
    mesh, material, method, integrator, output : the scene's tables.
    forces : the ``[[forces]]`` entries; default gravity alone.
    constraints : the ``[[constraints]]`` entries (per-component supports), besides
        ``[mesh] anchors``; default none.
    source : the TOML file it came from (relative paths are resolved from its folder).
    colliders : the ``[[colliders]]`` entries (`nnwarp.contact.tables`); default none.
    bodies : the ``[[bodies]]`` entries (several bodies in contact,
        `nnwarp.contact.bodies`); default none: the one body of ``[mesh]``,
        ``[material]`` and ``[method]``.
    """

    mesh: MeshSpec = MeshSpec()
    material: MaterialSpec = MaterialSpec()
    method: MethodSpec = MethodSpec()
    integrator: IntegratorSpec = IntegratorSpec()
    forces: tuple[ForceSpec, ...] = (ForceSpec(),)
    output: OutputSpec = OutputSpec()
    constraints: tuple[ConstraintSpec, ...] = ()
    source: Path | None = None
    colliders: tuple[ColliderSpec, ...] = ()
    bodies: tuple[BodySpec, ...] = ()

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
        tables = ("mesh", "material", "method", "integrator", "forces", "constraints", "output")
        _keys(data, (*tables, "colliders", "bodies"), where, "")
        for table in ("mesh", "material", "method", "integrator", "output"):
            if table in data and not isinstance(data[table], dict):
                raise ParameterError(f"{where}[{table}] must be a table")
        scene = Scene(
            mesh=_mesh(data.get("mesh", {}), where),
            material=_material(data.get("material", {}), where),
            method=_method(data.get("method", {}), where),
            integrator=_integrator(data.get("integrator", {}), where),
            forces=_forces(data.get("forces", [{"type": "gravity"}]), where),
            output=_output(data.get("output", {}), where),
            constraints=_constraints(data.get("constraints", []), where),
            source=source,
            colliders=parse_colliders(data.get("colliders", []), where),
            bodies=_bodies(data, where),
        )
        if scene.colliders and scene.method.on_residual == "refine":
            # the refinement solves the step without the contact: it would replace a
            # contact-corrected frame by one inside the collider
            raise ParameterError(
                f"{where}[method] on_residual = 'refine' cannot be used with [[colliders]]:"
                " the refinement does not see the contact and would undo it (use 'warn' or"
                " 'stop')"
            )
        if scene.bodies and scene.method.on_residual == "refine":
            raise ParameterError(
                f"{where}[method] on_residual = 'refine' cannot be used with [[bodies]]: the"
                " refinement does not see the contact (use 'warn' or 'stop')"
            )
        if scene.bodies and scene.constraints:
            raise ParameterError(
                f"{where}[[constraints]] cannot be used with [[bodies]] yet: anchor each"
                " body by its [bodies.mesh] anchors"
            )
        return scene

    def with_overrides(self, **values: Any) -> Scene:
        """A copy with command-line values replacing the file's.

        Parameters
        ----------
        values : any of mesh, anchors, resolution (mesh); material, young, poisson,
            density; method, net; integrator, dt, rayleigh; folder, frames, gif (output).
            ``mesh`` is a file or a beam generator name. The values are checked as in a file;
            their paths (mesh, anchors, domains, net, folder) are relative to the working
            directory, not to the scene file (a missing mesh or anchor file is refused here,
            naming the option and where it was looked for).
            With ``[[bodies]]`` they set every body's value (``resolution``: every
            generated body's); ``mesh`` and ``anchors`` are refused.
            A ``method`` other than NNWarp drops the file's NNWarp-only keys
            (`NNWARP_ONLY`: ``refine``, ``net``, ``dynamics_fix``), with a warning.

        Raises
        ------
        ParameterError
            On a bad value, naming the option (``--young: [material] young must be
            positive, got -5.0``), and the scene file's key too where the value conflicts
            with one of the file's.
        """
        given = {k: v for k, v in values.items() if v is not None}
        data = self.to_dict()
        dropped = _drop_nnwarp_only(data, given)
        data = _overridden(self, data, given)  # (a missing file: named by its option)
        try:
            scene = Scene.from_dict(data, self.source)
        except ParameterError as exc:
            raise _blame(self, given, exc) from None
        if dropped:
            where = f"{self.source}: " if self.source is not None else ""
            warnings.warn(
                f"{where}--method {given['method']}: dropped the file's NNWarp-only"
                f" [method] {', '.join(dropped)}",
                stacklevel=2,
            )
        return scene

    def to_dict(self) -> dict[str, Any]:
        """The scene as TOML-like data (None entries left out)."""

        def clean(d: dict[str, Any]) -> dict[str, Any]:
            out = {k: v for k, v in d.items() if v is not None}
            return {k: list(v) if isinstance(v, tuple) else v for k, v in out.items()}

        return {
            "mesh": _mesh_dict(self.mesh),
            "material": clean(vars(self.material).copy()),
            "method": clean(vars(self.method).copy()),
            "integrator": clean(vars(self.integrator).copy()),
            "forces": [{"type": f.type, **f.params} for f in self.forces],
            "constraints": [_constraint_dict(c) for c in self.constraints],
            "output": clean(vars(self.output).copy()),
            **({"colliders": [c.to_dict() for c in self.colliders]} if self.colliders else {}),
            **({"bodies": [_body_dict(b) for b in self.bodies]} if self.bodies else {}),
        }

    def resolve(self, path: str) -> str:
        """A path of the scene, relative to the scene file's folder when it is relative."""
        p = Path(path).expanduser()
        if p.is_absolute() or self.source is None:
            return str(p)
        return str(self.source.parent / p)


# --------------------------------------------------------------------------------------
# command-line overrides
# --------------------------------------------------------------------------------------

OVERRIDE_TABLES = {
    "mesh": ("path", "anchors", "resolution", "domains", "workers"),
    "material": ("model", "young", "poisson", "density"),
    "method": ("name", "net", "refine", "max_residual", "on_residual", "dynamics_fix"),
    "integrator": ("name", "dt", "rayleigh"),
    "output": ("folder", "frames", "gif"),
}
"""The keys `Scene.with_overrides` sets, by table."""

OVERRIDE_ALIAS = {
    "mesh": ("mesh", "path"),
    "material": ("material", "model"),
    "method": ("method", "name"),
    "integrator": ("integrator", "name"),
}
"""`Scene.with_overrides` values named after their table: (table, key)."""

NNWARP_ONLY = {"refine": 0, "net": MethodSpec.net, "dynamics_fix": AUTO}
"""``[method]`` keys of NNWarp alone, with their defaults (``dynamics_fix = "none"``
is every method's too)."""

PARTNERS = {"on_residual": "max_residual", "workers": "domains", "refine": "method"}
"""Overrides checked together with another one they need (``--on-residual stop`` its
``--max-residual``, ``--workers 2`` its ``--domains``, ``--refine`` its ``--method``)."""


def _option(key: str) -> str:
    """The ``nnwarp simulate`` option of a `Scene.with_overrides` value."""
    return "--" + {"folder": "out"}.get(key, key).replace("_", "-")


def _override_key(key: str) -> tuple[str, str]:
    """The (table, key) a `Scene.with_overrides` value sets."""
    if key in OVERRIDE_ALIAS:
        return OVERRIDE_ALIAS[key]
    table = next((t for t, ks in OVERRIDE_TABLES.items() if key in ks), None)
    if table is None:
        raise ParameterError(f"unknown scene setting {key!r}")
    return table, key


def _drop_nnwarp_only(data: dict[str, Any], given: dict[str, Any]) -> list[str]:
    """Drop from scene data (`Scene.to_dict`; its bodies' too) the NNWarp-only
    ``[method]`` keys (`NNWARP_ONLY`) the file sets, when ``given`` switches to another
    method and does not set them itself; the keys dropped."""
    if "method" not in given:
        return []
    try:
        (name,) = parse_methods(str(given["method"]))
    except (ParameterError, ValueError):  # refused by the parse, naming --method
        return []
    if name == "nnwarp":
        return []
    dropped = []
    for table in [data["method"], *(b["method"] for b in data.get("bodies", []))]:
        for key, default in NNWARP_ONLY.items():
            value = table.get(key, default)
            if key not in given and value not in (default, "none"):
                table.pop(key)
                dropped.append(f"{key} = {value!r}")
    return list(dict.fromkeys(dropped))


def _overridden(scene: Scene, data: dict[str, Any], given: dict[str, Any]) -> dict[str, Any]:
    """Scene data (`Scene.to_dict` of ``scene``) with the values ``given`` written in
    (`Scene.with_overrides`); a missing mesh or anchor file named by its option."""
    for key, value in given.items():
        if scene.bodies and key in ("mesh", "anchors"):
            where = f"{scene.source}: " if scene.source is not None else ""
            raise ParameterError(
                f"{where}[[bodies]]: --{key} cannot set every body's {key} (each body has"
                f" its own mesh); set it in each body's [bodies.mesh]"
            )
        table, name = _override_key(key)
        if table == "mesh" and name == "path":
            for k in ("path", "generator", "radii", "height"):
                data["mesh"].pop(k, None)
            kind = "box" if value == "beam" else value
            if kind in BEAM_KINDS:
                data["mesh"]["generator"] = value
            else:  # from the working directory, or a shipped mesh by name
                spec = Path(mesh_file(value))
                if not present(spec):
                    raise ParameterError(
                        f"--mesh: no mesh file {Path(value).absolute()} (a relative path is"
                        f" looked for in the working directory), nor a shipped mesh named"
                        f" {value!r}"
                    )
                data["mesh"]["path"] = str(spec.resolve())
                data["mesh"].pop("resolution", None)  # a generator's
                data["mesh"].pop("split", None)
            continue
        # Paths given on the command line are relative to the working directory.
        is_file = name == "anchors" and on_disk(value).is_file()  # (or its .gz twin)
        if name == "anchors" and not is_file and not any(c in value for c in "<>"):
            raise ParameterError(
                f"--anchors: no anchor file {Path(value).absolute()} (a relative path is"
                " taken from the working directory), and not a condition like 'x > 2.9'"
            )
        is_file |= name == "domains" and value not in ("auto", "generator")
        # a net is a file from the working directory, or a shipped net's name
        net_path = name == "net" and value != "shipped"
        if net_path and not Path(value).exists() and shipped_name(value) is not None:
            net_path = False
        if name == "folder" or is_file or net_path:
            value = str(Path(value).resolve())
        data[table][name] = value
        for body in data.get("bodies", []):  # the command line sets every body's
            generated = name == "resolution" and "path" not in body["mesh"]
            own = table == "material" or (table == "method" and name not in SCENE_ONLY)
            if own or generated:
                body[table][name] = value
    return data


def _blame(scene: Scene, given: dict[str, Any], error: ParameterError) -> ParameterError:
    """The error of overrides ``given`` that made a scene invalid, naming the options
    that did: a value bad in itself (refused on the default scene too) by its option
    alone, a value that conflicts with the file by its option and the file's key, else
    the options of the tables ``error`` (the combined scene's) names."""
    for where in (Scene(), scene):
        for key in given:
            one = {k: v for k, v in given.items() if k in (key, PARTNERS.get(key))}
            data = where.to_dict()
            _drop_nnwarp_only(data, one)
            try:
                Scene.from_dict(_overridden(where, data, one), where.source)
            except ParameterError as exc:
                return ParameterError(f"{', '.join(map(_option, one))}: {exc}")
    named = [k for k in given if f"[{_override_key(k)[0]}]" in str(error)] or list(given)
    return ParameterError(f"{', '.join(map(_option, named))}: {error}")


# --------------------------------------------------------------------------------------
# checking values
# --------------------------------------------------------------------------------------


def _clean(d: dict[str, Any]) -> dict[str, Any]:
    out = {k: v for k, v in d.items() if v is not None}
    return {k: list(v) if isinstance(v, tuple) else v for k, v in out.items()}


def _mesh_dict(m: MeshSpec) -> dict[str, Any]:
    """A ``[mesh]`` table as TOML-like data."""
    mesh = _clean({"anchors": m.anchors, "domains": m.domains})
    if m.path is None:
        mesh["resolution"] = list(m.resolution)
    if m.workers != 1:
        mesh["workers"] = m.workers
    mesh.update({"path": m.path} if m.path is not None else {"generator": m.generator})
    if m.split != "kuhn":
        mesh["split"] = m.split
    if m.path is None and m.generator == ANNULUS:
        mesh.update(radii=list(m.radii), height=m.height)
    return mesh


def _body_dict(b: BodySpec) -> dict[str, Any]:
    """A ``[[bodies]]`` entry as TOML-like data."""
    out: dict[str, Any] = {
        "name": b.name,
        "mesh": _mesh_dict(b.mesh),
        "material": _clean(vars(b.material).copy()),
        "method": {k: v for k, v in _clean(vars(b.method)).items() if k not in SCENE_ONLY},
        "offset": list(b.offset),
        "friction": b.friction,
    }
    if b.forces is not None:
        out["forces"] = [{"type": f.type, **f.params} for f in b.forces]
    return out


def _constraint_dict(c: ConstraintSpec) -> dict[str, Any]:
    """A ``[[constraints]]`` entry as TOML-like data."""
    out: dict[str, Any] = {"components": c.components}
    out.update({"where": c.where} if c.where is not None else {"nodes": list(c.nodes)})
    m = c.motion
    if m is not None:
        out["displacement"] = list(m.translation)
        if m.angle:
            rotation = {"axis": list(m.axis), "degrees": math.degrees(m.angle)}
            out["rotation"] = {**rotation, "center": list(m.center)}
        out["ramp"] = m.ramp
    return out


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
    try:  # (an integer past 64 bits failed in np.isfinite with a TypeError traceback)
        x = float(v) if isinstance(v, int | float) and not isinstance(v, bool) else math.nan
    except OverflowError:
        x = math.inf
    if not math.isfinite(x):
        raise ParameterError(f"{where}{key} must be a finite number, got {v!r}")
    if positive and not x > 0:
        raise ParameterError(f"{where}{key} must be positive, got {v!r}")
    return x


def _vector(v: Any, n: int, where: str, key: str, integer: bool = False) -> tuple:
    kind = int if integer else int | float
    ok = isinstance(v, list | tuple) and len(v) == n
    ok = ok and all(isinstance(x, kind) and not isinstance(x, bool) for x in v)
    if not ok or not np.all(np.isfinite(np.asarray(v, dtype=float))):
        what = "integers" if integer else "numbers"
        raise ParameterError(f"{where}{key} must be a list of {n} {what}, got {v!r}")
    return tuple(int(x) for x in v) if integer else tuple(float(x) for x in v)


def _nonzero(v: Any, where: str, key: str) -> tuple:
    """A (3,) vector that is not zero (a direction or an axis)."""
    out = _vector(v, 3, where, key)
    if not any(out):
        raise ParameterError(f"{where}{key} must not be zero, got {list(out)}")
    return out


def _node_list(v: Any, where: str) -> tuple[int, ...]:
    """A ``nodes`` key: a non-empty list of node ids, none repeated (a point force
    would act twice on a repeated node; a repeat is a typo for another node)."""
    if not isinstance(v, list) or not v:
        raise ParameterError(f"{where}nodes must be a non-empty list of node indices")
    nodes = _vector(v, len(v), where, "nodes", integer=True)
    ids, counts = np.unique(nodes, return_counts=True)
    if (counts > 1).any():
        raise ParameterError(f"{where}nodes lists node {int(ids[counts > 1][0])} more than once")
    return nodes


def _mesh(d: dict[str, Any], where: str) -> MeshSpec:
    w = f"{where}[mesh] "
    keys = (
        "path",
        "generator",
        "resolution",
        "anchors",
        "domains",
        "workers",
        "radii",
        "height",
        "split",
    )
    _keys(d, keys, where, "[mesh]")
    if "path" in d and "generator" in d:
        raise ParameterError(f"{w}give either path or generator, not both")
    path = _str(d, "path", "", w) if "path" in d else None
    generator = _str(d, "generator", "beam", w)
    if ("box" if generator == "beam" else generator) not in (*BEAM_KINDS, ANNULUS):
        raise ParameterError(
            f"{w}generator must be 'beam', {ANNULUS!r} or one of {', '.join(BEAM_KINDS)},"
            f" got {generator!r}"
        )
    annulus = path is None and generator == ANNULUS
    if not annulus and ("radii" in d or "height" in d):
        raise ParameterError(f"{w}radii and height belong to generator = {ANNULUS!r}")
    radii = _vector(d.get("radii", list(MeshSpec.radii)), 2, w, "radii")
    if not 0 < radii[0] < radii[1]:
        raise ParameterError(f"{w}radii must be [inner, outer] with 0 < inner < outer")
    height = _number(d, "height", MeshSpec.height, w, positive=True)
    if path is not None and "resolution" in d:
        raise ParameterError(f"{w}resolution belongs to a generator, not to a mesh file (path)")
    resolution = _vector(d.get("resolution", [24, 4, 4]), 3, w, "resolution", integer=True)
    if min(resolution) < 1:
        raise ParameterError(f"{w}resolution must be positive, got {list(resolution)}")
    anchors = _str(d, "anchors", "", w) if "anchors" in d else None
    domains = _str(d, "domains", "", w) if "domains" in d else None
    workers = d.get("workers", 1)
    if not isinstance(workers, int) or isinstance(workers, bool) or workers not in (1, 2):
        raise ParameterError(f"{w}workers must be 1 or 2, got {workers!r}")
    if workers == 2 and domains is None:
        raise ParameterError(f"{w}workers = 2 steps substructuring domains: give domains too")
    split = _str(d, "split", "kuhn", w)
    if split not in SPLITS:
        raise ParameterError(f"{w}split must be one of {', '.join(SPLITS)}, got {split!r}")
    if "split" in d and (path is not None or annulus):
        raise ParameterError(f"{w}split belongs to a generated beam ('beam' or a shape)")
    return MeshSpec(
        path, generator, resolution, anchors, domains, int(workers), radii, height, split
    )


def _material(d: dict[str, Any], where: str) -> MaterialSpec:
    w = f"{where}[material] "
    _keys(d, ("model", "young", "poisson", "density"), where, "[material]")
    spec = MaterialSpec(
        model=_str(d, "model", MaterialSpec.model, w),
        young=_number(d, "young", MaterialSpec.young, w, positive=True),
        poisson=_number(d, "poisson", MaterialSpec.poisson, w),
        density=_number(d, "density", MaterialSpec.density, w, positive=True),
    )
    check_density(spec.density, f"{w}density")
    try:
        material_by_name(spec.model, spec.young, spec.poisson)
    except ParameterError as exc:
        raise ParameterError(f"{w}{exc}") from None
    return spec


def _method(d: dict[str, Any], where: str) -> MethodSpec:
    w = f"{where}[method] "
    _keys(
        d,
        ("name", "net", "refine", "max_residual", "on_residual", "dynamics_fix"),
        where,
        "[method]",
    )
    name = _str(d, "name", MethodSpec.name, w)
    try:
        (name,) = parse_methods(name)
    except (ParameterError, ValueError):
        raise ParameterError(f"{w}name must be one of {', '.join(METHODS)}, got {name!r}") from None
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
    if on_residual != "warn" and max_residual is None:
        raise ParameterError(
            f"{w}on_residual = {on_residual!r} acts on frames over a threshold: give"
            " max_residual = R too (on the command line: give --max-residual R)"
        )
    if on_residual == "refine" and name != "nnwarp":
        raise ParameterError(f"{w}on_residual = 'refine' needs the nnwarp method, not {name!r}")
    fix = _str(d, "dynamics_fix", MethodSpec.dynamics_fix, w)
    if fix not in DYNAMICS_FIX_CHOICES:
        raise ParameterError(
            f"{w}dynamics_fix must be one of {', '.join(DYNAMICS_FIX_CHOICES)}, got {fix!r}"
        )
    if fix not in ("none", AUTO) and name != "nnwarp":
        raise ParameterError(f"{w}dynamics_fix corrects NNWarp's dynamics; the method is {name!r}")
    net = _str(d, "net", MethodSpec.net, w)
    if net != MethodSpec.net and name != "nnwarp":
        raise ParameterError(f"{w}net is NNWarp's network; the method is {name!r}")
    return MethodSpec(name, net, refine, max_residual, on_residual, fix)


def _integrator(d: dict[str, Any], where: str) -> IntegratorSpec:
    w = f"{where}[integrator] "
    _keys(d, ("name", "dt", "rayleigh"), where, "[integrator]")
    spec = IntegratorSpec(
        name=_str(d, "name", IntegratorSpec.name, w),
        dt=_number(d, "dt", IntegratorSpec.dt, w, positive=True),
        rayleigh=_vector(d.get("rayleigh", list(IntegratorSpec.rayleigh)), 2, w, "rayleigh"),
    )
    if min(spec.rayleigh) < 0:
        raise ParameterError(f"{w}rayleigh must be >= 0, got {list(spec.rayleigh)}")
    try:  # its range here, not when the scene is built (which named no file or key)
        Stepping(dt=spec.dt)
    except ParameterError as exc:
        raise ParameterError(f"{w}{exc}") from None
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
        if "type" not in e:  # (a misspelt key, such as kind = "gravity", named)
            has = f"; it has {', '.join(map(repr, e))}" if e else ""
            raise ParameterError(f"{w}needs type = one of {', '.join(FORCE_KEYS)}{has}")
        if kind not in FORCE_KEYS:
            raise ParameterError(f"{w}type must be one of {', '.join(FORCE_KEYS)}, got {kind!r}")
        _keys(e, FORCE_KEYS[kind], where, f"[[forces]] #{i + 1} ({kind})")
        p: dict[str, Any] = {}
        if kind == "gravity":
            p["g"] = list(_vector(e.get("g", [0.0, -9.81, 0.0]), 3, w, "g"))
            check_gravity(p["g"], f"{w}g")
        elif kind == "directional":
            if "direction" not in e:
                raise ParameterError(f"{w}directional force needs direction = [x, y, z]")
            p["direction"] = list(_nonzero(e["direction"], w, "direction"))
            p["magnitude"] = _number(e, "magnitude", 1.0, w)
            check_body_force(p["magnitude"], f"{w}magnitude")
        elif kind == "circular":
            if "axis" not in e:
                raise ParameterError(f"{w}circular force needs axis = [x, y, z]")
            p["axis"] = list(_nonzero(e["axis"], w, "axis"))
            if "center" in e:
                p["center"] = list(_vector(e["center"], 3, w, "center"))
            p["magnitude"] = _number(e, "magnitude", 1.0, w)
            check_body_force(p["magnitude"], f"{w}magnitude")
        elif kind in ("traction", "pressure"):
            if "where" not in e or kind not in e:
                raise ParameterError(
                    f'{w}{kind} load needs where = "x > 47.9" (the loaded boundary) and'
                    f" {kind} = {'[x, y, z]' if kind == 'traction' else 'p'}"
                )
            p["where"] = _str(e, "where", "", w)
            try:
                parse_predicate(p["where"])
            except ParameterError as exc:
                raise ParameterError(f"{w}where: {exc}") from None
            if kind == "traction":
                p["traction"] = list(_vector(e["traction"], 3, w, "traction"))
            else:
                p["pressure"] = _number(e, "pressure", 0.0, w)
            check_traction(p[kind], f"{w}{kind}")
        else:
            if "nodes" in e and "near" in e:
                raise ParameterError(f"{w}point force: give nodes or near, not both")
            if "nodes" not in e and "near" not in e:
                raise ParameterError(f"{w}point force needs nodes = [...] or near = [x, y, z]")
            if "nodes" in e:
                if "k" in e:  # (it was dropped without a word)
                    raise ParameterError(
                        f"{w}point force: k counts the nodes nearest near = [x, y, z]; with"
                        " nodes = [...] drop it"
                    )
                p["nodes"] = list(_node_list(e["nodes"], w))
            else:
                p["near"] = list(_vector(e["near"], 3, w, "near"))
                k = e.get("k", 1)
                if isinstance(k, bool) or not isinstance(k, int) or k < 1:
                    raise ParameterError(f"{w}k must be a positive integer, got {k!r}")
                p["k"] = k
            if "force" not in e:
                raise ParameterError(f"{w}point force needs force = [x, y, z]")
            p["force"] = list(_vector(e["force"], 3, w, "force"))
            check_force(p["force"], f"{w}force")
        out.append(ForceSpec(kind, p))
    return tuple(out)


def _constraints(entries: Any, where: str) -> tuple[ConstraintSpec, ...]:
    if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
        raise ParameterError(f"{where}constraints must be [[constraints]] tables")
    out = []
    for i, e in enumerate(entries):
        w = f"{where}[[constraints]] #{i + 1} "
        _keys(e, CONSTRAINT_KEYS, where, f"[[constraints]] #{i + 1}")
        if "where" in e and "nodes" in e:
            raise ParameterError(f"{w}gives both where and nodes; keep one of them")
        if "where" not in e and "nodes" not in e:
            raise ParameterError(f'{w}needs where = "x < 1e-9" or nodes = [...], one of them')
        components = e.get("components", "xyz")
        held = parse_components(components, w)
        shift = e.get("displacement")
        if shift is not None:  # (with a rotation too: the dropped part was ignored, unsaid)
            moved = [c for c, v in enumerate(_vector(shift, 3, w, "displacement")) if v != 0.0]
            dropped = [c for c in moved if c not in held]
            if dropped:
                raise ParameterError(
                    f"{w}displacement moves {'xyz'[dropped[0]]}, which components ="
                    f" {components!r} does not hold (add it to components, or drop that"
                    " part of the displacement)"
                )
        motion = _motion(e, w)
        if motion is not None and motion.angle and _rotation_keeps(motion.axis, held):
            if not any(motion.translation[c] for c in held):
                raise ParameterError(
                    f"{w}the rotation about {list(motion.axis)} leaves the held components"
                    f" {components!r} where they are and the displacement moves none of them:"
                    " the motion moves nothing (hold the components it turns)"
                )
        if "where" in e:
            text = _str(e, "where", "", w)
            try:
                parse_predicate(text)
            except ParameterError as exc:
                raise ParameterError(f"{w}where: {exc}") from None
            out.append(ConstraintSpec(where=text, components=components, motion=motion))
        else:
            nodes = _node_list(e["nodes"], w)
            out.append(ConstraintSpec(nodes=nodes, components=components, motion=motion))
    return tuple(out)


def _rotation_keeps(axis: tuple[float, ...], held: object) -> bool:
    """Whether a rotation about ``axis`` (3,) leaves every held component (indices 0-2) of
    every point unchanged: only a rotation about that coordinate axis does, and with two
    or three components held none does."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    held = list(held)
    return len(held) == 1 and abs(abs(a[held[0]]) - 1.0) < 1e-12


ROTATION_KEYS = ("axis", "degrees", "center")
"""Keys of a ``[[constraints]]`` entry's ``rotation`` table."""


def _motion(e: dict[str, Any], w: str) -> Motion | None:
    """The prescribed motion of a ``[[constraints]]`` entry, None if it has none."""
    if not any(k in e for k in ("displacement", "rotation")):
        if "ramp" in e:
            raise ParameterError(f"{w}ramp needs a displacement or a rotation to ramp")
        return None
    shift = _vector(e.get("displacement", [0.0, 0.0, 0.0]), 3, w, "displacement")
    axis, angle, center = None, 0.0, (0.0, 0.0, 0.0)
    if "rotation" in e:
        r = e["rotation"]
        if not isinstance(r, dict):
            raise ParameterError(
                f"{w}rotation must be a table like {{ axis = [1, 0, 0], degrees = 90,"
                " center = [0, 0, 0] }"
            )
        _keys(r, ROTATION_KEYS, w, "rotation")
        if "axis" not in r or "degrees" not in r:
            raise ParameterError(f"{w}rotation needs axis = [x, y, z] and degrees = angle")
        axis = _vector(r["axis"], 3, w, "rotation axis")
        angle = math.radians(_number(r, "degrees", 0.0, w))
        center = _vector(r.get("center", [0.0, 0.0, 0.0]), 3, w, "rotation center")
    ramp = _number(e, "ramp", 0.0, w)
    try:
        return Motion(shift, axis, angle, center, ramp)
    except ParameterError as exc:
        raise ParameterError(f"{w}{exc}") from None


def _bodies(data: dict[str, Any], where: str) -> tuple[BodySpec, ...]:
    """The ``[[bodies]]`` entries; each one's ``mesh``, ``material`` and ``method`` keys
    default to the scene's tables of those names, but for ``[mesh]`` keys that do not
    apply to its own mesh (a mesh file's none of the generator keys, the quarter
    annulus's no ``split``, a beam's no ``radii`` or ``height``)."""
    entries = data.get("bodies", [])
    if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
        raise ParameterError(f"{where}bodies must be [[bodies]] tables")
    out: list[BodySpec] = []
    for i, e in enumerate(entries):
        label = f"{where}[[bodies]] #{i + 1}"
        name = e.get("name", f"body{i + 1}")
        if not isinstance(name, str) or not name.strip():
            raise ParameterError(f"{label} name must be a non-empty string, got {name!r}")
        if name in (b.name for b in out):
            raise ParameterError(f"{label} name {name!r} is already the name of another body")
        label = f"{label} ({name})"
        _keys(e, BODY_KEYS, f"{label} ", "")
        tables = {}
        for table in ("mesh", "material", "method"):
            own = e.get(table, {})
            if not isinstance(own, dict):
                raise ParameterError(f"{label} {table} must be a table ([bodies.{table}])")
            scene_only = [k for k in SCENE_ONLY if table == "method" and k in own]
            if scene_only:  # (they were taken and ignored: one check of all the bodies)
                raise ParameterError(
                    f"{label} [method] {scene_only[0]}: the physics check's threshold acts on"
                    " the frames of all the bodies at once; set it in the scene's [method],"
                    " not in [bodies.method]"
                )
            merged = dict(data.get(table, {}))
            if table == "mesh" and ("path" in own or "generator" in own):
                merged.pop("path", None)
                merged.pop("generator", None)
            if table == "mesh":  # the scene's keys that do not apply to its mesh are not its
                mine = {**merged, **own}
                if "path" in mine:
                    unused = ("resolution", "split", "radii", "height")
                elif mine.get("generator") == ANNULUS:
                    unused = ("split",)
                else:
                    unused = ("radii", "height")
                for key in unused:
                    merged.pop(key, None)
            tables[table] = {**merged, **own}
        mesh = _mesh(tables["mesh"], f"{label} ")
        if mesh.domains is not None:
            raise ParameterError(
                f"{label} [mesh] domains: substructuring does not run with [[bodies]] yet"
            )
        method = _method(tables["method"], f"{label} ")
        offset = _vector(e.get("offset", [0.0, 0.0, 0.0]), 3, f"{label} ", "offset")
        forces = _forces(e["forces"], f"{label} ") if "forces" in e else None
        friction = _number(e, "friction", 0.0, f"{label} ")
        if friction < 0:
            raise ParameterError(f"{label} friction must be >= 0, got {friction!r}")
        material = _material(tables["material"], f"{label} ")
        out.append(BodySpec(name, mesh, material, method, offset, forces, friction))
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
    name = _str(d, "name", OutputSpec.name, w)
    if name.strip() in (".", "..") or any(c in name for c in "/\\"):
        raise ParameterError(
            f"{w}name must be a plain file name (the frames' stem inside [output] folder),"
            f" got {name!r}"
        )
    return OutputSpec(
        folder=_str(d, "folder", OutputSpec.folder, w),
        frames=frames,
        gif=gif,
        name=name,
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
    setup : its body, stepping and loads (`nnwarp.sim.setup.Setup`).
    simulator : the method's simulator (`nnwarp.sim.simulator.Simulator`).
    forces : (n,3) constant external nodal forces.
    setup_seconds : wall time of building the simulator (factorizations included).
    bodies : with ``[[bodies]]``, each body's set-up (``setup`` is the first's, the
        simulator a `MultiBodySimulator` over their stacked nodes); else empty.
    """

    scene: Scene
    setup: Setup
    simulator: Simulator
    forces: np.ndarray
    setup_seconds: float
    bodies: tuple[Setup, ...] = ()

    @property
    def mesh(self) -> TetMesh:
        """The rest mesh stepped: the bodies' side by side with ``[[bodies]]``."""
        return self.simulator.mesh if self.bodies else self.setup.mesh

    @property
    def anchors(self) -> np.ndarray:
        return self.setup.anchors


def load_scene_mesh(scene: Scene) -> tuple[TetMesh, np.ndarray]:
    """The scene's rest mesh and (k,) anchor nodes (see `scene_constraints` for the
    per-component constraints)."""
    return _scene_mesh(scene)[:2]


def _scene_mesh(
    scene: Scene, body: BodySpec | None = None
) -> tuple[TetMesh, np.ndarray, np.ndarray]:
    """Mesh, (k,) anchors and (j,) fixed DOFs of ``[mesh]`` (an anchor DOF file's
    partially fixed nodes; no DOF otherwise); for a ``[[bodies]]`` entry, the mesh moved
    by its offset (and named after it) before the anchors are taken."""
    m = scene.mesh
    where = f"{scene.source}: " if scene.source is not None else ""
    none = np.zeros(0, dtype=np.int64)
    if m.path is None:
        try:  # (a shape too coarse for its parts was refused naming neither file nor key)
            if m.generator == ANNULUS:
                mesh = quarter_annulus(m.radii[0], m.radii[1], m.height, m.resolution, ANNULUS)
                anchors, dofs = none, none
            else:
                mesh, anchors, dofs = load_constrained(m.generator, None, m.resolution, m.split)
        except ParameterError as exc:
            raise ParameterError(
                f"{where}[mesh] generator {m.generator!r}, resolution {list(m.resolution)}: {exc}"
            ) from None
    else:
        spec = mesh_file(scene.resolve(m.path), m.path)
        if not present(Path(spec)):
            folder = "the scene's folder" if scene.source is not None else "the working directory"
            raise ParameterError(
                f"{where}[mesh] path: no mesh file {Path(spec).absolute()} (a relative path"
                f" is looked for in {folder}), nor a shipped mesh named {m.path!r}"
            )
        if m.anchors is None and not scene.constraints:  # the <mesh>.constraint.txt
            try:
                mesh, anchors, dofs = load_constrained(spec)
            except ParameterError as exc:
                raise ParameterError(f"{where}[mesh] anchors: {exc}") from None
        else:  # [[constraints]] alone are the supports: no anchor file is guessed
            mesh, anchors, dofs = read_mesh(spec), none, none
    if body is not None:  # the file's numbering kept: point-force ids are the file's
        X = mesh.X + np.asarray(body.offset)
        mesh = TetMesh(X, mesh.tets, body.name, node_map=mesh.node_map, index_base=mesh.index_base)
    if m.anchors is None:
        return mesh, anchors, dofs
    file = Path(scene.resolve(m.anchors))
    if on_disk(file).is_file():  # a .gz twin alone is read as the file
        try:
            return (mesh, *constraints_from_file(file, mesh))
        except ParameterError as exc:
            raise ParameterError(f"{where}[mesh] anchors: {exc}") from None
    return mesh, _anchor_nodes(mesh, m.anchors, file, f"{where}[mesh] anchors: "), none


def _anchor_nodes(mesh: TetMesh, text: str, file: Path, what: str) -> np.ndarray:
    """The nodes of an anchor predicate (`constraint_nodes`), not all of them; ``file``
    is where an anchor file of that name was looked for."""
    if not any(c in text for c in "<>"):
        if file.exists():
            kind = "a folder" if file.is_dir() else "not a regular file"
            raise ParameterError(f"{what}{file.absolute()} is {kind}, not an anchor file")
        raise ParameterError(
            f"{what}no anchor file {file.absolute()} (a relative path is taken from the"
            " scene's folder), and not a condition like 'x > 2.9'"
        )
    try:
        parse_predicate(text)
    except ParameterError as exc:
        raise ParameterError(f"{what}{exc}") from None
    nodes = constraint_nodes(mesh, text, what)
    if nodes.size == mesh.n_nodes:
        raise ParameterError(f"{what}{text!r} selects all {mesh.n_nodes} nodes; none would move")
    return nodes


def scene_constraints(
    scene: Scene, mesh: TetMesh, anchored: np.ndarray | None = None
) -> tuple[np.ndarray, tuple[Prescribed, ...]]:
    """The ``[[constraints]]`` tables on a mesh: (j,) sorted DOFs ``3 * node +
    component`` they fix, and the motions of those that move (``displacement``,
    ``rotation``).

    Parameters
    ----------
    scene, mesh : the scene and its rest mesh.
    anchored : (a,) the DOFs ``[mesh] anchors`` holds at zero; default none.

    Raises
    ------
    ParameterError
        On a predicate that selects no node or a node outside the mesh, or a DOF that
        an entry moves and ``[mesh] anchors`` or another entry holds (`_moved`); names
        the scene file and the tables.
    """
    where = f"{scene.source}: " if scene.source is not None else ""
    m = scene.mesh
    default = "" if m.anchors is not None else " (not given: the generated beam's +x end)"
    held = [(f"[mesh] anchors{default}", np.zeros(0) if anchored is None else anchored)]
    dofs = [np.zeros(0, dtype=np.int64)]
    moving = []
    for i, c in enumerate(scene.constraints):
        what = f"{where}[[constraints]] #{i + 1} "
        if c.where is not None:
            nodes = constraint_nodes(mesh, c.where, what)
        else:
            nodes = mesh.from_file_nodes(np.asarray(c.nodes), f"{what}nodes")
        dofs.append(component_dofs(nodes, c.components))
        held.append((f"[[constraints]] #{i + 1}", dofs[-1]))
        if c.motion is not None:
            moving.append(Prescribed(nodes, c.motion, c.components))
    for i, c in enumerate(scene.constraints):  # (the motion won, unsaid)
        if c.motion is None:
            continue
        own = held[i + 1][1]
        moved = own[_moved(c.motion, mesh.X, own, 1e-9 * _size(mesh))]
        for other, fixed in held[: i + 1] + held[i + 2 :]:
            both = np.intersect1d(moved, fixed)
            if both.size:
                dof = int(both[0])
                raise ParameterError(
                    f"{where}[[constraints]] #{i + 1} moves {both.size} DOF(s) that {other}"
                    f" holds at zero (first: the {'xyz'[dof % 3]} of the node at rest position"
                    f" {mesh.X[dof // 3].tolist()}); a DOF is held or moved, not both: drop"
                    " those nodes or components from one of them"
                )
    return np.unique(np.concatenate(dofs)), tuple(moving)


def _moved(motion: Motion, X: np.ndarray, dofs: np.ndarray, tol: float) -> np.ndarray:
    """(k,) whether a motion moves each DOF (k,) ``3 * node + component`` of rest
    positions X (n,3) at some time: its shift has that component, or its rotation turns
    it. A point r = X - center turned by phi about the unit axis a moves by
    (cos phi - 1) r_perp + sin phi (a x r_perp), r_perp = r - (r.a) a; a component of
    that vanishes at every phi only where both terms' components are zero (to ``tol``,
    a length): a node on the axis, or the axis's own component."""
    rows, comp = np.arange(len(dofs)), dofs % 3
    out = np.asarray(motion.translation)[comp] != 0.0
    if motion.angle:
        a = np.asarray(motion.axis)
        r = X[dofs // 3] - np.asarray(motion.center)
        perp = r - np.outer(r @ a, a)
        turned = np.cross(a, perp)
        out |= (np.abs(perp[rows, comp]) > tol) | (np.abs(turned[rows, comp]) > tol)
    return out


def scene_setup(scene: Scene, body: BodySpec | None = None) -> Setup:
    """The scene's `nnwarp.sim.setup.Setup`: body (anchors and ``[[constraints]]``,
    moving ones included), stepping and loads; ``body``: the scene is that
    ``[[bodies]]`` entry's (`_body_setup`), its mesh moved by the entry's offset."""
    where = f"{scene.source}: " if scene.source is not None else ""
    mesh, anchors, dofs = _scene_mesh(scene, body)
    anchored = np.union1d(component_dofs(anchors, "xyz"), dofs)
    fixed, moving = scene_constraints(scene, mesh, anchored)
    dofs = np.union1d(dofs, fixed).astype(np.int64)
    mat, integ = scene.material, scene.integrator
    try:
        solid = Body(
            mesh,
            anchors,
            mat.model,
            mat.young,
            mat.poisson,
            mat.density,
            fixed_dofs=dofs,
            prescribed=moving,
        )
    except ParameterError as exc:
        raise ParameterError(f"{where}[[constraints]]: {exc}") from None
    if solid.anchors.size == mesh.n_nodes:  # (the simulator's own error named [method] name)
        keys, how = "[mesh] anchors", "anchored"
        if scene.constraints:
            keys, how = "[mesh] anchors and [[constraints]]", "anchored or constrained"
        raise ParameterError(
            f"{where}{keys}: every node of {mesh.name} is {how} ({mesh.n_nodes} nodes);"
            " nothing to simulate"
        )
    table = "[[bodies.forces]]" if body is not None and body.forces is not None else "[[forces]]"
    for i, f in enumerate(scene.forces):  # a surface load's where must select a triangle
        if f.type in ("traction", "pressure"):
            surface_faces(mesh, f.params["where"], f"{where}{table} #{i + 1} ({f.type})")
    loads = []
    for i, f in enumerate(scene.forces):  # a point load's nodes or near/k, named as a key
        try:
            loads.append(f.to_field(mesh))
        except ParameterError as exc:
            message = str(exc).removeprefix("[[forces]] point ")
            raise ParameterError(f"{where}{table} #{i + 1} ({f.type}) {message}") from None
    return Setup(solid, Stepping(integ.name, integ.dt, integ.rayleigh), tuple(loads))


def scene_domains(scene: Scene, mesh: TetMesh, anchors: np.ndarray) -> Domains:
    """The scene's substructuring `Domains` (``[mesh] domains``)."""
    spec = scene.mesh.domains
    if spec == "auto":
        from nnwarp.substructure.decompose import decompose  # needs coacd

        return Domains.from_labels(mesh, decompose(mesh, anchors=anchors), anchors)
    if spec == "generator":
        where = f"{scene.source}: " if scene.source is not None else ""
        if scene.mesh.path is not None:
            raise ParameterError(f"{where}[mesh] domains = 'generator' needs a generated beam")
        if scene.mesh.generator == ANNULUS:  # ("unknown beam kind 'quarter-annulus'")
            raise ParameterError(
                f"{where}[mesh] domains = 'generator' needs a beam shape's parts; the"
                f" {ANNULUS} has none (give a domains file or 'auto')"
            )
        kind = "box" if scene.mesh.generator == "beam" else scene.mesh.generator
        return Domains.from_labels(mesh, beam_shape_domains(kind, scene.mesh.resolution), anchors)
    return Domains.from_file(mesh, _domains_file(scene), anchors)


def _domains_file(scene: Scene) -> str:
    """The path of the scene's ``[mesh] domains`` file; refused, naming the key and the
    path, where there is no such file."""
    path = Path(scene.resolve(str(scene.mesh.domains)))
    found = on_disk(path)  # a .gz twin is read as the file
    if found.is_file():
        return str(path)
    where = f"{scene.source}: " if scene.source is not None else ""
    if found.exists():
        what = "a folder" if found.is_dir() else "not a regular file"
        raise ParameterError(
            f"{where}[mesh] domains: {found.absolute()} is {what}, not a domains file"
        )
    folder = "the scene's folder" if scene.source is not None else "the working directory"
    raise ParameterError(
        f"{where}[mesh] domains: no domains file {path.absolute()} (a relative path is taken"
        f" from {folder}), nor 'auto' or 'generator'"
    )


def substructured_simulator(scene: Scene, setup: Setup, options: BuildOptions) -> Simulator:
    """Substructured NNWarp of a scene with ``[mesh] domains`` (`build_substructured`).

    Raises
    ------
    ParameterError
        On per-component or moving constraints (``[[constraints]]``, or an anchor
        file's partly fixed nodes), which it does not hold; names the file and the keys.
    """
    body = setup.body
    if body.constrained or body.moving is not None:
        where = f"{scene.source}: " if scene.source is not None else ""
        what = "[[constraints]]" if scene.constraints else "[mesh] anchors (partly fixed nodes)"
        raise ParameterError(
            f"{where}[mesh] domains cannot be used with {what}: substructured NNWarp holds"
            " whole anchored nodes only, not per-component or moving constraints; drop"
            f" [mesh] domains or {what}"
        )
    domains = scene_domains(scene, setup.mesh, setup.anchors)
    if scene.mesh.workers == 2 and domains.n_domains < 2:
        where = f"{scene.source}: " if scene.source is not None else ""
        raise ParameterError(
            f"{where}[mesh] workers = 2 (--workers) steps the domains split over two"
            f" processes, and [mesh] domains = {scene.mesh.domains!r} gives one domain; give"
            " workers = 1 or domains with at least two"
        )
    return build_substructured(setup, options, domains, scene.mesh.workers)


def scene_net(scene: Scene) -> MLP | None:
    """NNWarp's net of the scene: the shipped one of its material or its ``[method] net``
    (None for a method without a net)."""
    if scene.method.name not in ("nnwarp", "rotated"):
        return None
    where = f"{scene.source}: " if scene.source is not None else ""
    if scene.method.net == "shipped":
        model = scene.material.model
        if shipped_name(model) is None:  # (the error named neither the file nor a key)
            raise NetFileError(
                f"{where}[material] model",
                f"{model!r} has no shipped net for [method] name = {scene.method.name!r}"
                f" (shipped: {', '.join(SHIPPED)}); give [method] net = FILE (a net trained"
                " for it) or another [method] name (e.g. 'full')",
            )
        return load_shipped_net(model)
    path = Path(scene.resolve(scene.method.net))
    if not path.is_file() and shipped_name(scene.method.net) is None:
        raise NetFileError(
            f"{where}[method] net",
            f"no network file {path.absolute()} (a relative path is taken from the scene's folder)"
            f" and no shipped net of that name ({', '.join(SHIPPED)})",
        )
    try:
        return load_net(net_file(path, scene.method.net), expect_material=scene.material.model)
    except NetFileError as exc:
        raise NetFileError(f"{where}[method] net", str(exc)) from None


def build_simulator(scene: Scene, device: str = "cpu") -> SceneSetup:
    """The scene's set-up, simulator and constant nodal forces.

    Parameters
    ----------
    scene : the scene.
    device : where NNWarp's step runs ("cpu": numpy; "cuda", "torch-cpu": torch; see
        `nnwarp.sim.simulator.BuildOptions`).

    Returns
    -------
    SceneSetup; ``setup.simulator.step(state, setup.forces)`` advances one frame.
    """
    t0 = time.perf_counter()
    if scene.bodies:
        return _build_bodies(scene, device, t0)
    if scene.mesh.domains not in (None, "auto", "generator"):
        _domains_file(scene)  # before the mesh is read
    setup = scene_setup(scene)
    check_anchored(scene, setup)
    colliders: list[Collider] = []
    if scene.colliders:  # refused, read and checked before any simulator is built
        where = f"{scene.source}: " if scene.source is not None else ""
        if scene.mesh.domains is not None:
            raise ParameterError(
                f"{where}[[colliders]]: contact runs unsubstructured; drop [mesh] domains"
            )
        if device != "cpu":
            raise ParameterError(
                f"{where}[[colliders]]: contact runs with the numpy step (device 'cpu'),"
                f" not device {device!r}"
            )
        colliders = [c.build(scene.resolve) for c in scene.colliders]
        _check_clear_of_colliders(setup.mesh, colliders, f"{where}[mesh] ")
    # a scene's NNWarp evaluates its net and solves its step exactly (float64)
    options = BuildOptions(
        net=scene_net(scene),
        net_dtype="float64",
        solve_dtype="float64",
        refine=scene.method.refine,
        device=device,
        dynamics_fix=scene.method.dynamics_fix,
    )
    if scene.mesh.domains is not None:
        where = f"{scene.source}: " if scene.source is not None else ""
        if scene.method.name != "nnwarp" or device != "cpu":
            raise ParameterError(
                f"{where}[mesh] domains: substructuring runs the nnwarp method on the CPU,"
                f" not {scene.method.name!r} on {device!r}"
            )
        if scene.method.dynamics_fix not in ("none", AUTO):
            raise ParameterError(
                f"{where}[mesh] domains: substructured NNWarp has no dynamics fix; drop"
                f" [method] dynamics_fix = {scene.method.dynamics_fix!r} or [mesh] domains"
            )
        method = scene.method
        if method.refine or method.on_residual == "refine":  # they were ignored
            what = "refine" if method.refine else "on_residual = 'refine'"
            raise ParameterError(
                f"{where}[mesh] domains: substructured NNWarp has no refinement yet; drop"
                f" [method] {what} (--refine, --on-residual refine) or [mesh] domains"
                " (its frames are checked, and max_residual warns or stops)"
            )
        sim = substructured_simulator(scene, setup, options)
    else:
        where = f"{scene.source}: " if scene.source is not None else ""
        sim = _built(where, scene.method.name, setup, options)
    if scene.colliders:
        sim = ContactSimulator(sim, colliders)
    return SceneSetup(scene, setup, sim, setup.forces(), time.perf_counter() - t0)


def _body_setup(scene: Scene, b: BodySpec, label: str) -> tuple[Scene, Setup]:
    """A ``[[bodies]]`` entry as a one-body scene and its set-up, the mesh moved by the
    body's offset (anchor predicates and loads taken on the moved mesh)."""
    forces = b.forces if b.forces is not None else scene.forces
    one = replace(
        scene, mesh=b.mesh, material=b.material, method=b.method, forces=forces,
        colliders=(), bodies=(),
    )  # fmt: skip
    try:
        setup = scene_setup(one, b)
        check_anchored(one, setup, "[[forces]]" if b.forces is None else "[[bodies.forces]]")
        return one, setup
    except ParameterError as exc:  # (the scene file named once, in the label)
        where = f"{scene.source}: " if scene.source is not None else ""
        raise ParameterError(f"{label}: {str(exc).removeprefix(where)}") from None


def _built(where: str, method: str, setup: Setup, options: BuildOptions) -> Simulator:
    """`build` of the method, with a `ParameterError` of the method's own (a simulator
    knows no scene file) prefixed by ``where`` (the scene file, or the body) and
    ``[method] name``."""
    try:
        return build(method, setup, options)
    except ParameterError as exc:
        if where and str(exc).startswith(where):
            raise
        raise ParameterError(f"{where}[method] name = {method!r}: {exc}") from None


ANCHORED_METHODS = ("nnwarp", "rotated")
"""The methods whose features measure the distance to fully anchored nodes."""


def check_anchored(
    scene: Scene, setup: Setup, table: str = "[[forces]]", method: str | None = None
) -> None:
    """Refuse NNWarp (or ``rotated``) where its features are undefined before it is
    built, naming the scene file and the key (the simulator's own error named ``[method]
    name``): a body with no fully anchored node (``[mesh] anchors``), a zero gravity
    as the first body force, whose direction they take (``[[forces]] #k g``; ``table``:
    the entries' table), or no body force and forces that sum to zero
    (`Setup.summed_forces`). ``method``: the method run, default the scene's ``[method]
    name`` (``nnwarp solve --method`` runs another)."""
    name = scene.method.name if method is None else method
    if name not in ANCHORED_METHODS:
        return
    where = f"{scene.source}: " if scene.source is not None else ""
    for i, load in enumerate(setup.loads):  # `Setup.feature_field`'s choice
        if isinstance(load, Gravity | DirectionalField | CircularField):
            if isinstance(load, Gravity) and not any(load.g):
                raise ParameterError(
                    f"{where}{table} #{i + 1} g: NNWarp's features (method"
                    f" {name!r}) take the direction of the first body force, and"
                    f" g = {list(load.g)} has none; give a non-zero g or drop the entry"
                )
            break
    else:  # (the features took gravity's direction, unsaid, under a couple)
        if setup.summed_forces() is None:
            has = "its loads' forces sum to zero" if setup.loads else "it has no load"
            raise ParameterError(
                f"{where}{table}: NNWarp's features (method {name!r}) take the direction of"
                f" the first gravity, directional or circular entry, else of the summed"
                f" forces, and {has}; add a directional entry to give them one"
                " (magnitude = 0 adds no load), or use another method"
            )
    if setup.anchors.size:
        return
    m = scene.mesh
    if setup.body.constrained:
        has = "only per-component constraints, no fully anchored node"
    elif m.path is None and m.generator == ANNULUS:
        has = f"no anchors (generator = {ANNULUS!r} has none by default)"
    else:
        has = "no anchors"
    raise ParameterError(
        f"{where}[mesh] anchors: NNWarp's features (method {name!r}) measure the"
        f" distance to fully anchored nodes, and {setup.mesh.name} has {has}; give [mesh]"
        " anchors (a condition like 'x < 1e-9' or an anchor DOF file), or use another"
        " method (linear, corotational, full)"
    )


def _build_bodies(scene: Scene, device: str, t0: float) -> SceneSetup:
    """`build_simulator` of a scene with ``[[bodies]]``."""
    where = f"{scene.source}: " if scene.source is not None else ""
    if device != "cpu":
        raise ParameterError(f"{where}[[bodies]]: several bodies run on the CPU only")
    labels = [f"{where}[[bodies]] #{i + 1} ({b.name})" for i, b in enumerate(scene.bodies)]
    ones, setups = zip(
        *(_body_setup(scene, b, label) for b, label in zip(scene.bodies, labels, strict=True)),
        strict=True,
    )
    colliders = [c.build(scene.resolve) for c in scene.colliders]
    for setup, label in zip(setups, labels, strict=True):
        _check_clear_of_colliders(setup.mesh, colliders, f"{label}: ")
    X = np.vstack([s.mesh.X for s in setups])
    overlap = _rest_overlap([s.mesh for s in setups])  # before they are joined into one mesh
    if overlap > 1e-9 * float(np.linalg.norm(X.max(axis=0) - X.min(axis=0))):
        raise ParameterError(
            f"{where}[[bodies]] offset: the bodies overlap at rest (by {overlap:.3g});"
            " move them apart"
        )
    sims = []
    for b, one, setup, label in zip(scene.bodies, ones, setups, labels, strict=True):
        try:
            net = scene_net(one)
        except NetFileError as exc:  # (the scene file named once, in the label)
            raise NetFileError(label, str(exc).removeprefix(where)) from None
        options = BuildOptions(
            net=net,
            net_dtype="float64",
            solve_dtype="float64",
            refine=b.method.refine,
            device=device,
            dynamics_fix=b.method.dynamics_fix,
        )
        sims.append(_built(f"{label}: ", b.method.name, setup, options))
    sim = MultiBodySimulator(
        sims,
        [s.body.density for s in setups],
        colliders,
        [b.friction for b in scene.bodies],
        names=[b.name for b in scene.bodies],
    )
    forces = np.vstack([s.forces() for s in setups])
    return SceneSetup(scene, setups[0], sim, forces, time.perf_counter() - t0, bodies=tuple(setups))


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
        (`nnwarp.sim.residual`; a substructured run's glued pose under the whole body's).
    inverted : each written frame's number of elements with det F < 0.1.
    over_threshold : frames whose residual exceeded ``[method] max_residual`` (before
        any refinement).
    colliders : the scene's static colliders (for exports, `nnwarp.render.export`).
    interface_share : for a substructured run, the share of its largest frame's squared
        nodal residual at the domains' interface nodes: the domains' kinks there are
        strain full FEM does not have, so its residual reads larger than full-space
        NNWarp's at the same error (None for other runs).
    residual_floor : the largest relative residual the material's round-off alone leaves
        in a frame (`nnwarp.sim.residual.Residual.floor`); residuals near it say nothing
        of the poses, and are not acted on by ``max_residual``.
    """

    pvd: Path
    frames: int
    gif: Path | None
    seconds: float
    stopped: str | None = None
    residuals: list[float] = field(default_factory=list)
    inverted: list[int] = field(default_factory=list)
    over_threshold: int = 0
    colliders: tuple[Collider, ...] = ()
    interface_share: float | None = None
    residual_floor: float = 0.0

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
            out["residual_floor"] = self.residual_floor
            out["residual_resolved"] = out["residual_max"] > RESOLVED * self.residual_floor
        if self.interface_share is not None:
            out["residual_interface_share"] = self.interface_share
        return out


def _check_refine_fallback(scene: Scene, sim: object) -> None:
    """Refuse ``on_residual = "refine"`` where the refinement cannot run: a simulator
    without a refiner (the torch path: an AttributeError traceback) or a body with
    prescribed motion (the refiner zeroed the turned face, and the check then read 3.5e-8
    of a pose that dropped its constraint)."""
    where = f"{scene.source}: " if scene.source is not None else ""
    if not hasattr(sim, "refiner"):
        raise ParameterError(
            f'{where}[method] on_residual = "refine" (--on-residual refine) refines'
            f" full-space NNWarp on the CPU; {type(sim).__name__} has no refinement: use"
            " warn or stop"
        )
    if getattr(getattr(sim, "linear", None), "prescribed", None) is not None:
        raise ParameterError(
            f'{where}[method] on_residual = "refine": the refinement does not hold'
            " prescribed displacements yet ([[constraints]] with a displacement or a"
            " rotation); use warn or stop"
        )


def run_scene(scene: Scene, progress: bool = True, device: str = "cpu") -> SceneResult:
    """Simulate a scene: VTU frames with a PVD index, and a GIF when ``output.gif``.

    The frames are stepped by `nnwarp.sim.run.run_simulation` and written as they are
    computed (atomically), so an interrupted or failed run keeps every finished frame.
    A step that fails its checks (a state that is not finite, runaway kinetic energy, a
    displacement beyond 10 x the model's bounding-box diagonal) or that raises an nnwarp
    error (e.g. Newton failing in full FEM) ends the run early; the reason is in
    `SceneResult.stopped`. Every frame gets the physics check of the set-up
    (`nnwarp.sim.residual.setup_check`), acted on by ``[method] max_residual``.

    Parameters
    ----------
    scene : the scene.
    progress : show a tqdm progress bar on stderr.
    device : where NNWarp's step runs (`build_simulator`).

    Returns
    -------
    SceneResult.

    Raises
    ------
    RenderError
        Before anything is built, when ``output.gif`` asks for a GIF and pyvista or
        imageio is missing (`nnwarp.render.offscreen.check_gif_writer`).
    KeyboardInterrupt
        (and `Terminated`) on Ctrl-C or SIGTERM, after the frames written so far are
        indexed (and, with ``output.gif``, made a GIF); its ``scene_result`` is their
        `SceneResult` (``nnwarp simulate`` exports it and writes its ``--json``).
    """
    t0 = time.perf_counter()
    out = scene.output
    if out.gif:  # the renderer is there, or the run is not started
        where = f"{scene.source}: " if scene.source is not None else ""
        check_gif_writer(f"{where}[output] gif = true (--gif)")
    folder = prepare_output_folder(scene.resolve(out.folder), "[output] folder (--out)")
    built = build_simulator(scene, device)
    mesh, sim, f = built.mesh, built.simulator, built.forces
    method = scene.method
    if method.on_residual == "refine" and method.max_residual is not None:
        _check_refine_fallback(scene, sim)
    writer = FrameWriter(mesh, folder, name=out.name)
    # A GIF holds at most ~100 frames: every `stride`-th one.
    stride = max(1, int(np.ceil(out.frames / 100)))
    kept: list[np.ndarray] = []
    # every frame checked against the whole body's material (a substructured run's
    # glued pose too, as `nnwarp compare` checks its substructured row), or each body's
    if built.bodies:
        check = MultiBodyCheck(sim, [setup_check(s) for s in built.bodies])
    else:
        check = setup_check(built.setup)
    residuals: list[float] = []
    inverted: list[int] = []
    over = 0
    # a substructured run: the share of its worst frame's squared residual at the
    # domains' interfaces (their kinks are strain full FEM does not have)
    interface = None
    if isinstance(sim, SubstructuredSimulator):
        interface = np.unique(np.concatenate(sim.domains.interfaces))
    shares: list[float] = []
    floors: list[float] = []
    fallback = RefineOptions(iterations=max(method.refine, 10))
    bar = tqdm(total=out.frames, desc=f"{method.name} {mesh.name}", disable=not progress)

    def after_step(k: int, before: State, new: State, forces: np.ndarray) -> State:
        nonlocal over
        extra = {}
        # contact nodes carry the contact forces, which the check does not model
        contact = {}
        if isinstance(sim, ContactSimulator):
            contact = {"exclude": sim.last.nodes}
        elif built.bodies:  # (each body's contact nodes too)
            contact = {"exclude": sim.contact_nodes}
        r = check.step(before, new.u, forces, **contact)
        floor = r.floor
        # (a residual at the material's round-off says nothing of the pose: not acted on)
        flagged = (
            method.max_residual is not None and r.relative > method.max_residual and r.resolved
        )
        if flagged:
            if method.on_residual == "stop":
                raise SimulationError(  # (its message starts with "frame k:")
                    f"relative residual {r.relative:.3g} exceeds [method]"
                    f" max_residual = {method.max_residual:g}",
                    frame=k,
                )
            if method.on_residual == "refine":
                dt = scene.integrator.dt
                starts = {"nnwarp": new.u, "predictor": before.u + dt * before.v}
                u, _ = sim.refiner.step(before, starts, forces, fallback)
                # (it was State(u, (u - u0) / dt, new.acc): Newmark's refined frames 8-12 %
                # off full FEM while the check read 1e-7, each step exact from a wrong v)
                new = sim.with_refined_pose(before, new, u)
                r = check.step(before, new.u, forces)
            elif over == 0:
                warnings.warn(
                    f"frame {k}: relative residual {r.relative:.3g} exceeds [method]"
                    f" max_residual = {method.max_residual:g}; the pose is far from the"
                    " material's equilibrium (later frames are counted, not warned)",
                    stacklevel=4,
                )
        extra["residual"] = r.nodal
        if "u_linear" in new.aux:
            extra["linear_displacement"] = new.aux["u_linear"]
        elif isinstance(sim, MultiBodySimulator):  # the bodies' aux are "<i>/u_linear"
            linear = sim.linear_displacement(new)
            if linear is not None:
                extra["linear_displacement"] = linear
        writer.write(new.time, new.u, **extra)
        # the frame's figures once it is written: an interrupt in the write kept one
        # figure more than the frames (a residual_max_frame of a frame that was not)
        residuals.append(r.relative)  # (a stopped frame, not written, is not counted)
        floors.append(floor)
        over += flagged
        inverted.append(r.inverted)
        if interface is not None:
            total = float(np.sum(r.nodal**2))
            shares.append(float(np.sum(r.nodal[interface] ** 2)) / total if total > 0 else 0.0)
        if out.gif and (k % stride == stride - 1 or k == out.frames - 1):  # and the last
            kept.append(new.u)
        bar.update()
        return new

    stopped = None
    interrupted: BaseException | None = None
    try:
        run_simulation(sim, f, out.frames, after_step=after_step, size=_size(mesh))
    except SimulationError as exc:  # frame k (0-based) is the k-th file
        stopped = f"{exc} ({len(writer.entries)} frame(s) written before it)"
    except NNWarpError as exc:
        stopped = f"step {len(writer.entries) + 1} failed: {exc}"
    except (KeyboardInterrupt, Terminated) as exc:
        interrupted = exc
        stopped = f"interrupted after {len(writer.entries)} frame(s)"
    finally:
        bar.close()
        sim.close()  # a substructured run's worker process
    if not writer.entries:  # an index listing no frame, so the PVD named below exists
        writer._write_pvd()
    gif = None
    if out.gif and kept:  # of the frames done, also when stopped early or interrupted
        from nnwarp.render.export import collider_meshes

        try:
            from nnwarp.render.offscreen import render_gif  # needs pyvista

            gif = render_gif(
                mesh,
                kept,
                folder / f"{out.name}.gif",
                fps=min(20.0, 1.0 / (scene.integrator.dt * stride)),
                title=f"{method.name}: {mesh.name}",
                obstacles=[
                    (V, F) for _, V, F in collider_meshes(mesh, getattr(sim, "colliders", ()))
                ],
            )
        except Exception as exc:  # the interrupt, and the frames' figures, go on (a
            # failed GIF after a whole run lost the --json and the exports with it)
            warnings.warn(f"{folder / out.name}.gif: not made ({exc})", stacklevel=2)
    result = SceneResult(
        writer.pvd_path,
        len(writer.entries),
        gif,
        time.perf_counter() - t0,
        stopped,
        residuals,
        inverted,
        over,
        tuple(getattr(sim, "colliders", ())),
        shares[int(np.argmax(residuals))] if shares else None,
        max(floors, default=0.0),
    )
    if interrupted is not None:  # the interrupt goes on, with the figures of what was done
        interrupted.scene_result = result
        raise interrupted
    _warn_if_inverted(scene, inverted)
    return result


def _warn_if_inverted(scene: Scene, inverted: list[int]) -> None:
    """Warn where a run's frames have elements with det F < 0.1 and the method is not
    full FEM: an elastic body rarely comes near inversion, a warp or linear elasticity
    far from the material's pose does. (The authors' dragon under gravity at 25 % of its
    size: NNWarp's frames had up to 265 such elements, and a step residual up to 5e5
    times the load, with no word said; with ``--refine 3`` none, residual 0.006.)"""
    worst = max(inverted, default=0)
    if worst == 0 or scene.method.name == "full":
        return
    where = f"{scene.source}: " if scene.source is not None else ""
    first = next(k for k, n in enumerate(inverted) if n)
    if scene.method.name not in ("nnwarp", "rotated"):
        cure = "compare with --method full"
    elif scene.mesh.domains is not None:
        cure = (
            "compare with --method full, or drop [mesh] domains and refine full-space"
            " NNWarp's steps (--refine 3)"
        )
    elif scene.method.refine:
        cure = f"refine them further (more than --refine {scene.method.refine})"
    else:
        cure = "refine its steps (--refine 3, or [method] refine)"
    warnings.warn(
        f"{where}{scene.method.name}'s frames have nearly inverted elements (det F < 0.1:"
        f" at most {worst}, from frame {first} on); the poses are likely far from the"
        f" material's: {cure}",
        stacklevel=3,
    )


def _rest_points(mesh: TetMesh, nodes: np.ndarray, samples: int = 2000) -> np.ndarray:
    """(k,3) the rest positions of ``nodes`` and of tet centroids (at most ``samples`` of
    them, evenly taken): what must not lie inside another body or a collider at rest
    (the centroids see a body on top of another, whose surface nodes lie on each other's
    surface, and a thin collider through a body between its nodes)."""
    pick = np.linspace(0, mesh.n_tets - 1, min(samples, mesh.n_tets)).astype(np.int64)
    return np.vstack([mesh.X[nodes], mesh.X[mesh.tets[pick]].mean(axis=1)])


def _rest_overlap(meshes: list[TetMesh]) -> float:
    """The deepest any body's surface nodes or tet centroids (`_rest_points`) lie inside
    another body at rest, >= 0."""
    deepest = 0.0
    for i, a in enumerate(meshes):
        points = _rest_points(a, a.boundary_nodes)
        for j, b in enumerate(meshes):
            lo, hi = b.X.min(axis=0), b.X.max(axis=0)
            near = np.all((points >= lo) & (points <= hi), axis=1)
            if i == j or not near.any():
                continue
            faces = np.asarray(b.boundary_faces, dtype=np.int64)
            d = surface_distance(points[near], b.X, faces)[0]
            deepest = max(deepest, float(-d.min()))
    return deepest


def _check_clear_of_colliders(mesh: TetMesh, colliders: list[Collider], where: str) -> None:
    """Refuse a body whose rest pose lies inside a static collider: contact would push
    its nodes out in the first frames and crush or blow up the body (measured: a plane
    through the beam left 714 tets with J < 0.1 after 2 frames). Its nodes and tet
    centroids are tested (`_rest_points`): a wall through the beam between two planes of
    nodes cut 24 of its 288 tets and was let through."""
    points = _rest_points(mesh, np.arange(mesh.n_nodes))
    inside = first_inside(colliders, points, 1e-9 * _size(mesh))
    if inside is not None:
        k, count, depth = inside
        raise ParameterError(
            f"{where}the body lies inside [[colliders]] #{k + 1} at rest ({count} of the"
            f" {len(points)} points tested, its nodes and tet centres, up to {depth:.3g}"
            " deep); move the body or the collider so that they only touch"
        )


def _size(mesh: TetMesh) -> float:
    """The diagonal of a mesh's rest bounding box."""
    return float(np.linalg.norm(mesh.X.max(axis=0) - mesh.X.min(axis=0)))
