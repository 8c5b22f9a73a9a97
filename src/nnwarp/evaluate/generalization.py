"""The generalization suite: static equilibria of every method against full FEM of the
same material, on models, anchor layouts, loads and deformation levels the shipped net
was not trained on.

A case is (model, load, level):

- models: the authors' dragon and armadillo with their anchor files; bodies standing on
  several separately anchored regions (the armadillo on its two feet, ``y < 0.05``; the
  bunny tetrahedralized from ``classic/bunny.off``, anchored at its base; a generated
  table on four legs); the generated beam shapes (T, L, Y, bent, twisted, tapered);
- loads: gravity (-y), uniform body forces along +x, -x, +y, +z, -z and the diagonal
  (1, -1, 1) / sqrt 3 (with gravity seven directions over the whole sphere, not only the
  training quadrant) and a circular field about the vertical axis through the body's
  centre, all 9.8 per unit volume (density 1);
- levels: Young's modulus set so that linear elasticity's max |u| is 5, 10 or 25 % of
  the bounding-box diagonal (u is linear in 1/E, so one linear solve fixes E).

Methods (`nnwarp.evaluate.compare`): linear, force-rotated linear (Eq. 6 without the
net), NNWarp with the beam-trained net and with the family-trained net, the lower-energy
of those two by the error estimate (`METHODS`), NNWarp refined by K quasi-Newton iterations
(`nnwarp.sim.refine`), and optionally co-rotational FEM (its own Newton solve, slow on
the large models). Per case:
each method's relative L2 error against full FEM, its physics check (relative
equilibrium residual, elements with det F < 0.1), and for NNWarp the share of free nodes
outside the net's training coverage per feature. A case where full FEM fails is kept
with the reason; so is one where the load buckles the body (`nnwarp.sim.stability`:
the linearized critical load factor of the linear branch is below 1, so full FEM's
equilibrium is on another branch than the linear one every warp starts from), with its
load factor.

Two of the full suite's bodies are not new to every row: its table and its L are
members of the family net's training set (`nnwarp.data.family.FAMILY`, the same meshes
and anchors, trained with force directions over the whole sphere). Their cases are
marked (``"trained_on": ["family"]``), and the goals are also given over the cases held
out for every net ("held_out").

The summary (`summarize`) gives, per level, the worst NNWarp / linear error ratio and the
worst refined error, the cases where NNWarp is worse than linear or inverts elements
where full FEM does not, and the Spearman rank correlation between the residual and the
true error over every (case, method) row: whether the residual can be trusted without
a reference; all of it over every case ("levels") and over the cases where full FEM
does not buckle ("levels_stable"), and the issue's goals over both ("goals").
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from functools import cache
from pathlib import Path

import numpy as np

from nnwarp.data.family import FAMILY, table_mesh
from nnwarp.errors import ConvergenceError, MeshError, NNWarpError, ParameterError
from nnwarp.evaluate.compare import SETTLE, CompareConfig, build_simulator
from nnwarp.evaluate.metrics import relative_l2
from nnwarp.fem.assembly import ElasticBody
from nnwarp.fem.loads import CircularField, DirectionalField, ForceField, Gravity
from nnwarp.fem.materials import canonical_material, material_by_name
from nnwarp.mesh.anchors import anchors_from_file, anchors_where
from nnwarp.mesh.generate import beam_shape_domains
from nnwarp.mesh.io import read_domains, read_mesh
from nnwarp.mesh.load import beam_like
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.nn.features import FEATURE_NAMES
from nnwarp.nn.nets import FAMILY_NET, load_shipped_net
from nnwarp.sim.full import solve_static
from nnwarp.sim.refine import RefineOptions
from nnwarp.sim.registry import build
from nnwarp.sim.residual import PhysicsCheck
from nnwarp.sim.setup import Body, Setup
from nnwarp.sim.simulator import BuildOptions
from nnwarp.sim.stability import linear_stability
from nnwarp.substructure.domains import Domains
from nnwarp.substructure.simulate import build_substructured

LEVELS: tuple[float, ...] = (0.05, 0.10, 0.25)
"""Linear max |u| as a share of the bounding-box diagonal."""

G = 9.8
"""Body force per unit volume of every load (gravity at density 1)."""

LOADS: tuple[str, ...] = ("gravity", "+x", "-x", "+y", "+z", "-z", "diagonal", "circular")

METHODS: tuple[str, ...] = (
    "linear",
    "rotated",
    "nnwarp",
    "family",
    "substructured",
    "chosen",
    "refined",
    "corotational",
)
"""Row names, in the order they run. "nnwarp" uses the given (default the shipped, beam-
trained) net, "family" the family-trained net (`nnwarp.data.family`), "chosen" whichever
of the warped poses (the two nets', and the substructured one where it ran) has the
smallest error estimate (`nnwarp.evaluate.choice`, no reference needed; "pick" names it,
"pick_by_potential" the one of lowest potential energy), "refined"
`refine` quasi-Newton iterations from the lowest-energy of every pose computed;
"substructured" NNWarp with the family net on the model's domains (the authors' files,
a beam shape's own parts), settled by its damped dynamics
(`nnwarp.evaluate.compare.SETTLE`); opt-in, like "corotational"."""


BEAM_SHAPES: tuple[str, ...] = ("T", "L", "Y", "bent", "twisted", "tapered")


@dataclass(frozen=True)
class Model:
    """A mesh and its anchors; ``group`` says which kind of case it is."""

    name: str
    mesh: TetMesh
    anchors: np.ndarray
    group: str
    domains: np.ndarray | None = None
    """(m,) substructuring domain label a tet, where the model has domains."""
    trained_on: tuple[str, ...] = ()
    """The rows whose net was trained on this very body and anchor layout ("family":
    the full suite's table and L are two of `nnwarp.data.family.FAMILY`'s members), for
    which its cases are not held out (`family_bodies`)."""


@cache
def _family_members() -> tuple[tuple[TetMesh, np.ndarray], ...]:
    """The family net's training bodies (`FAMILY`): (mesh, sorted anchors) each, built once."""
    members = []
    for make, predicate in FAMILY.values():
        mesh = make()
        members.append((mesh, np.sort(anchors_where(mesh, predicate))))
    return tuple(members)


def family_bodies(model: Model) -> Model:
    """``model`` marked ``trained_on = ("family",)`` where its mesh and anchors are those
    of a member of the family net's training set (`FAMILY`: the same tets and anchors,
    and the same nodes up to a translation and a scale, which NNWarp's features do not
    see: the quick suite's table, twice the training table's size, was counted as held
    out), else unchanged."""
    mesh = model.mesh
    for member, anchors in _family_members():
        if member.n_nodes != mesh.n_nodes or member.n_tets != mesh.n_tets:
            continue
        same = np.array_equal(member.tets, mesh.tets) and np.allclose(
            _unit_box(member.X), _unit_box(mesh.X), rtol=0.0, atol=1e-12
        )
        if same and np.array_equal(anchors, np.sort(model.anchors)):
            return replace(model, trained_on=("family",))
    return model


def _unit_box(X: np.ndarray) -> np.ndarray:
    """(n,3) rest positions X (n,3) moved to a corner at 0 and scaled to a largest extent
    of 1."""
    corner = X.min(axis=0)
    return (X - corner) / float(np.ptp(X, axis=0).max())


def _table(cell: float = 0.25) -> tuple[TetMesh, np.ndarray]:
    """The training family's table (`nnwarp.data.family.table_mesh`), anchored at its feet."""
    mesh = table_mesh(cell)
    return mesh, anchors_where(mesh, FAMILY["table"][1])


def _bunny(classic: Path) -> tuple[TetMesh, np.ndarray]:
    from nnwarp.mesh.tetrahedralize import tetrahedralize_surface

    mesh = tetrahedralize_surface(classic / "bunny.off", min_ratio=2.0, name="bunny")
    base = float(mesh.X[:, 1].min()) + 0.04 * float(np.ptp(mesh.X[:, 1]))
    return mesh, anchors_where(mesh, f"y < {base}")


def models(meshes: Path, quick: bool = False) -> list[Model]:
    """The suite's models (see the module docstring); ``quick``: two small beam shapes
    and the table at twice its size (``cell`` 0.5: the same mesh scaled, a family
    training body).

    Parameters
    ----------
    meshes : the folder with ``nnwarp-authors/`` and ``classic/``.
    quick : the small set the test suite runs.
    """
    if quick:
        out = [_shape(k, (8, 2, 2)) for k in ("T", "twisted")]
        out.append(Model("table", *_table(0.5), "several anchored regions"))
        return [family_bodies(m) for m in out]
    authors = meshes / "nnwarp-authors"
    out = []
    files = {"dragon": "dragon4", "armadillo": "armadilo4"}  # the authors' spelling
    labels = {}
    for name, anchor_file in (("dragon", "dragon3.1"), ("armadillo", "armadillo.1")):
        mesh = read_mesh(authors / f"{name}.1")
        anchors = anchors_from_file(authors / f"{anchor_file}.constraint.txt", mesh.n_nodes)
        labels[name] = read_domains(authors / f"{files[name]}.domains.txt", mesh.n_tets)
        out.append(Model(name, mesh, anchors, "authors' model", labels[name]))
    arm = read_mesh(authors / "armadillo.1")
    feet = anchors_where(arm, "y < 0.05")
    out.append(Model("armadillo feet", arm, feet, "several anchored regions", labels["armadillo"]))
    out.append(Model("bunny", *_bunny(meshes / "classic"), "several anchored regions"))
    out.append(Model("table", *_table(), "several anchored regions"))
    out += [_shape(k, (24, 4, 4)) for k in BEAM_SHAPES]
    return [family_bodies(m) for m in out]


def _shape(kind: str, resolution: tuple[int, int, int]) -> Model:
    """A beam shape built like the training beam, with its generator's own domains."""
    labels = beam_shape_domains(kind, resolution)
    return Model(kind, *beam_like(kind, resolution), "beam shape", labels)


def load_field(name: str, mesh: TetMesh) -> ForceField:
    """The force field of a `LOADS` name on a mesh (circular: about the vertical axis
    through the mesh's centre)."""
    if name == "gravity":
        return Gravity((0.0, -G, 0.0), 1.0)
    if name == "circular":
        return CircularField(tuple(mesh.X.mean(axis=0)), (0.0, 1.0, 0.0), G)
    if name == "diagonal":
        return DirectionalField((1.0, -1.0, 1.0), G)
    axis = {"x": 0, "y": 1, "z": 2}[name[1]]
    direction = np.zeros(3)
    direction[axis] = 1.0 if name[0] == "+" else -1.0
    return DirectionalField(tuple(direction), G)


def young_for_level(mesh: TetMesh, anchors: np.ndarray, forces: np.ndarray, level: float) -> float:
    """Young's modulus at which linear elasticity's max |u| is `level` x the diagonal."""
    setup = Setup(Body(mesh, anchors, young=1.0, poisson=0.3))
    u, _ = build("linear", setup).equilibrium(forces)
    diagonal = float(np.linalg.norm(np.ptp(mesh.X, axis=0)))
    return float(np.linalg.norm(u, axis=1).max()) / (level * diagonal)


def coverage_share(sim: object, a: np.ndarray) -> dict[str, float]:
    """Share of NNWarp's free nodes whose net inputs leave the training coverage, per
    feature, at linear displacement a (n,3)."""
    if sim.coverage is None:
        return {}
    x, _ = sim.frame.inputs(a, sim.static, sim.frame.curl(a))
    lo, hi = sim.coverage
    free = np.ones(len(x), dtype=bool)
    free[sim.anchors] = False
    outside = ((x < lo) | (x > hi))[free]
    return {n: float(outside[:, k].mean()) for k, n in enumerate(FEATURE_NAMES)}


def run_case(
    model: Model,
    load: str,
    level: float,
    methods: Sequence[str] = METHODS,
    refine: int | RefineOptions = 10,
    material: str = "neo-hookean",
    net: object | None = None,
    family_net: object | None = None,
) -> dict:
    """One case: full FEM's equilibrium and every method's, with their checks (net:
    NNWarp's, default the shipped net of the material; family_net: the "family" row's,
    default the shipped ``neo-hookean-family``).

    Returns
    -------
    dict with "model", "group", "load", "level", "young", "nodes", "full" ({"ok",
    "reason", "seconds", "inverted"}), "methods" (name -> {"error", "residual",
    "inverted", "min_j", "seconds"}), "coverage" (feature -> share) and "poses" (name ->
    (n,3), dropped from JSON).
    """
    mesh, anchors = model.mesh, model.anchors
    field = load_field(load, mesh)
    forces = field.nodal_forces(mesh.X, mesh.node_volumes)
    E = young_for_level(mesh, anchors, forces, level)
    body = ElasticBody(mesh, material_by_name(material, E, 0.3), anchors, 1.0)
    check = PhysicsCheck.for_body(body)
    row = {
        "model": model.name,
        "group": model.group,
        "trained_on": list(model.trained_on),
        "load": load,
        "level": level,
        "young": E,
        "nodes": mesh.n_nodes,
        "methods": {},
        "coverage": {},
        "poses": {},
    }
    t0 = time.perf_counter()
    try:
        u_full, _ = solve_static(body, forces)
        full = check.static(u_full, forces)
        row["full"] = {"ok": True, "reason": "", "inverted": full.inverted}
    except (ConvergenceError, NNWarpError) as exc:
        row["full"] = {"ok": False, "reason": str(exc).split("\n")[0][:200], "inverted": None}
        u_full = None
    row["full"]["seconds"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    stability = linear_stability(body, forces)
    row["full"]["load_factor"] = stability.as_dict()["load_factor"]
    row["full"]["buckles"] = stability.buckles
    row["full"]["stability_seconds"] = time.perf_counter() - t0
    if stability.buckles and row["full"]["ok"]:
        row["full"]["reason"] = stability.reason
    row["poses"]["full"] = u_full
    config = CompareConfig(material=material, young=E, poisson=0.3, net_dtype="float64")

    def potential(u: np.ndarray) -> float:
        return body.energy(u) - float(np.sum(forces * u))

    warped: dict[str, tuple[object, np.ndarray, np.ndarray]] = {}  # name -> (sim, u, a)
    estimator = None  # an NNWarp simulator whose refiner gives the error estimates
    for method in sorted(methods, key=METHODS.index):
        t0 = time.perf_counter()
        extra: dict = {}
        if method in ("nnwarp", "family", "rotated"):
            which = family_net if method == "family" else net
            if method == "family" and which is None:
                which = load_shipped_net(FAMILY_NET)
            name = "rotated" if method == "rotated" else "nnwarp"
            sim = build_simulator(name, mesh, anchors, config, which, static=True)
            sim.set_field(field)
            u, a, info = sim.quasi_static(forces)
            extra = {"converged": bool(info["converged"]), "potential": potential(u)}
            if method != "rotated":
                warped[method] = (sim, u, a)
                estimator = estimator or sim
            if method == "nnwarp":
                row["coverage"] = coverage_share(sim, a)
        elif method == "chosen":
            if not warped:
                raise ParameterError("the chosen row needs the nnwarp or family row")
            for k, (_, u, _) in warped.items():  # as nnwarp.evaluate.choice.choose_static
                r = row["methods"][k]
                r.setdefault("estimate", estimator.static_error_estimate(u, forces))
            pick = min(warped, key=lambda k: row["methods"][k]["estimate"])
            u = warped[pick][1]
            by_energy = min(warped, key=lambda k: row["methods"][k]["potential"])
            extra = {"pick": pick, "pick_by_potential": by_energy}
        elif method == "refined":
            if not warped:
                sim = build_simulator("nnwarp", mesh, anchors, config, net, static=True)
                sim.set_field(field)
                warped["nnwarp"] = (sim, *sim.quasi_static(forces)[:2])
            sim, _, a = next(iter(warped.values()))
            starts = {k: v[1] for k, v in warped.items()}  # every warped pose, and the
            starts.update(sim.static_starts(forces, a))  # force-rotated and linear ones
            u = sim.refine_static(starts, forces, refine)
            info = sim.last_refine
            extra = {"start": info.start, "iterations": info.iterations}
            if info.retried:  # the starts refined, with their refined estimates
                extra["retried"] = dict(info.retried)
        elif method == "substructured":
            if model.domains is None:
                continue  # a model without domains has no such row
            settle = Setup(Body(mesh, anchors, material, E, 0.3), SETTLE, (field,))
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")  # strays of the authors' files, merges
                    domains = Domains.from_labels(mesh, model.domains, anchors)
            except MeshError as exc:  # e.g. anchored regions joined in a loop
                row["methods"][method] = {"failed": str(exc).split("\n")[0][:200]}
                continue
            # the family net: on the dragon at 25 % it gives 6.7 % against the beam net's 12.7 %
            family = family_net if family_net is not None else load_shipped_net(FAMILY_NET)
            options = BuildOptions(net=family, net_dtype="float64")
            try:
                with build_substructured(settle, options, domains) as sub:
                    u, settled = sub.equilibrium(forces)
            except NNWarpError as exc:  # e.g. a domain frame turning too fast to settle
                row["methods"][method] = {"failed": str(exc).split("\n")[0][:200]}
                continue
            extra = {"converged": settled, "domains": domains.n_domains, "potential": potential(u)}
            if warped:  # a candidate of the chosen row and a start of the refined one
                warped[method] = (next(iter(warped.values()))[0], u, None)
        else:
            sim = build_simulator(method, mesh, anchors, config, net, static=True)
            try:
                u, _ = sim.equilibrium(forces)
            except (ConvergenceError, NNWarpError) as exc:
                row["methods"][method] = {"failed": str(exc).split("\n")[0][:200]}
                continue
        r = check.static(u, forces)
        row["methods"][method] = {
            "error": None if u_full is None else relative_l2(u, u_full),
            "residual": r.relative,
            "inverted": r.inverted,
            "min_j": r.min_j,
            "seconds": time.perf_counter() - t0,
            **extra,
        }
        row["poses"][method] = u
    # The error estimate of every pose, by one warped simulator's refiner (it depends on
    # the mesh, anchors and material only; built here when no warped row ran).
    if estimator is None:
        estimator = build_simulator("nnwarp", mesh, anchors, config, net, static=True)
    for method, r in row["methods"].items():
        if "failed" not in r and "estimate" not in r:
            u = row["poses"][method]
            r["estimate"] = estimator.static_error_estimate(u, forces, method == "refined")
    return row


def run_suite(
    meshes: Path,
    quick: bool = False,
    loads: Sequence[str] | None = None,
    levels: Sequence[float] = LEVELS,
    methods: Sequence[str] | None = None,
    refine: int | RefineOptions = 10,
    progress: Callable[[str], None] | None = None,
    keep_poses: int = 5,
    net: object | None = None,
    only: Sequence[str] | None = None,
    family_net: object | None = None,
    on_case: Callable[[dict], None] | None = None,
    done: Sequence[dict] = (),
    material: str = "neo-hookean",
) -> dict:
    """Every case of the suite (see the module docstring).

    Parameters
    ----------
    meshes : folder with ``nnwarp-authors/`` and ``classic/``.
    quick : small models, gravity and two directions, the 10 % and 25 % levels.
    loads, levels, methods : override the defaults (`LOADS`, `LEVELS`, and `METHODS`
        without co-rotational FEM, whose Newton solve takes minutes on the large models).
    refine : iterations of the refined row, or its `RefineOptions`.
    progress : called with a line per case.
    keep_poses : keep the poses of this many worst NNWarp cases (for pictures).
    net : NNWarp's net, default the shipped Neo-Hookean one.
    only : run only the models of these names (or groups).
    on_case : called with each case's row when it is done, without its poses (what an
        interrupted run keeps, `benchmarks/generalization.py`); rows taken from ``done``
        too.
    done : rows of an earlier run with the same settings (`resumed_rows` of its JSON):
        their cases are kept, in the suite's order, and not run again. They have no
        poses, so they are not among the pictured worst cases.
    material : full FEM's and the nets' material (the net's own); for one other than
        Neo-Hookean the "family" and "substructured" rows, whose net is the Neo-Hookean
        family net, are left out (they were run, and full FEM was Neo-Hookean for every
        net).

    Returns
    -------
    {"cases": [row, ...], "summary": `summarize`, "worst": [(row index, poses), ...],
    "material": the material's name}.
    """
    if loads is None:
        loads = ("gravity", "+x", "+z") if quick else LOADS
    if quick:
        levels = tuple(v for v in levels if v >= 0.1) or levels
    if methods is None:
        methods = tuple(m for m in METHODS if m not in ("corotational", "substructured"))
    material = canonical_material(material)
    if material != "neo-hookean":  # the family net is Neo-Hookean's
        methods = tuple(m for m in methods if m not in ("family", "substructured"))
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise ParameterError(f"unknown method(s) {bad}; choose from {', '.join(METHODS)}")
    bad = [w for w in loads if w not in LOADS]
    if bad:
        raise ParameterError(f"unknown load(s) {bad}; choose from {', '.join(LOADS)}")
    cases = []
    chosen = models(meshes, quick)
    if only is not None:
        chosen = [m for m in chosen if m.name in only or m.group in only]
        if not chosen:
            raise ParameterError(f"no model named {list(only)}")
    earlier = {case_key(row): row for row in done}
    keys = [(model.name, load, level) for model in chosen for load in loads for level in levels]
    stray = sorted(set(earlier) - set(keys))
    if stray:
        raise ParameterError(
            f"{len(stray)} earlier case(s) are not cases of this run, e.g."
            f" {' '.join(map(str, stray[0]))}: resume with the earlier run's settings"
        )
    by_name = {model.name: model for model in chosen}
    for name, load, level in keys:
        if (name, load, level) in earlier:
            row = earlier[name, load, level]
            note = " (done in the earlier run)"
        else:
            row = run_case(by_name[name], load, level, methods, refine, material, net, family_net)
            note = ""
        cases.append(row)
        if on_case is not None:  # before the line: a case said done is kept
            on_case({k: v for k, v in row.items() if k != "poses"})
        if progress is not None:
            progress(_progress_line(row) + note)
    order = [i for i in _worst(cases) if "poses" in cases[i]][:keep_poses]
    worst = [(i, cases[i]["poses"]) for i in order]
    for row in cases:
        row.pop("poses", None)
    return {"cases": cases, "summary": summarize(cases), "worst": worst, "material": material}


def case_key(row: dict) -> tuple[str, str, float]:
    """(model, load, level): what names a case among a suite's rows."""
    return row["model"], row["load"], float(row["level"])


_NUMBERS = ("residual", "min_j", "estimate", "potential", "seconds")
"""A method entry's numbers that may be non-finite (JSON writes those as null)."""


def resumed_rows(cases: Sequence[dict]) -> list[dict]:
    """The case rows of a suite's JSON (`to_json`) as `run_suite` makes them, for its
    ``done``: JSON writes non-finite numbers as null, and a null residual, J, estimate
    or potential is NaN again (an error stays null: no reference; a load factor stays
    None, as `run_case` gives an unknown one)."""
    rows = []
    for case in cases:
        row = {**case, "full": dict(case["full"]), "methods": {}}
        for name, entry in case["methods"].items():
            row["methods"][name] = {
                k: float("nan") if v is None and k in _NUMBERS else v for k, v in entry.items()
            }
        rows.append(row)
    return rows


def _progress_line(row: dict) -> str:
    parts = [f"{row['model']} {row['load']} {100 * row['level']:.0f}% (E={row['young']:.4g}):"]
    if not row["full"]["ok"]:
        parts.append(f"full FEM failed ({row['full']['reason'][:80]})")
    for m, r in row["methods"].items():
        if "failed" in r:
            parts.append(f"{m} failed")
        elif r["error"] is not None:
            parts.append(f"{m} {100 * r['error']:.1f}%")
    return " ".join(parts)


def _worst(cases: list[dict]) -> list[int]:
    """Case indices by NNWarp's error over linear's, worst first (cases with both)."""
    scored = []
    for i, row in enumerate(cases):
        m = row["methods"]
        if m.get("nnwarp", {}).get("error") is not None and m.get("linear", {}).get("error"):
            scored.append((m["nnwarp"]["error"] / m["linear"]["error"], i))
    return [i for _, i in sorted(scored, reverse=True)]


REFINED_GOAL = {0.05: 0.02, 0.10: 0.02, 0.25: 0.05}
"""The issue's bound on the refined error per level."""


def _level_entry(rows: list[dict]) -> dict:
    """The goals' figures of one level's cases (see `summarize`)."""
    entry: dict = {"cases": len(rows)}
    for m in ("rotated", "nnwarp", "family", "substructured", "chosen", "refined"):
        ratio = [
            (c["methods"][m]["error"] / c["methods"]["linear"]["error"], c)
            for c in rows
            if c["methods"].get(m, {}).get("error") is not None
            and c["methods"].get("linear", {}).get("error")
        ]
        if not ratio:
            continue
        worst = max(ratio, key=lambda t: t[0])
        entry[f"{m}_worst_ratio"] = worst[0]
        entry[f"{m}_worst_ratio_case"] = f"{worst[1]['model']} {worst[1]['load']}"
        entry[f"{m}_above_linear"] = sum(r > 1.0 for r, _ in ratio)
        entry[f"{m}_above_third"] = sum(r > 1.0 / 3.0 for r, _ in ratio)
        entry[f"{m}_inverts"] = sum(
            c["methods"][m]["inverted"] > 0 and c["full"]["inverted"] == 0 for _, c in ratio
        )
    refined = [
        (c["methods"]["refined"]["error"], c)
        for c in rows
        if c["methods"].get("refined", {}).get("error") is not None
    ]
    if refined:
        worst = max(refined, key=lambda t: t[0])
        entry["refined_worst"] = worst[0]
        entry["refined_worst_case"] = f"{worst[1]['model']} {worst[1]['load']}"
        entry["refined_worse_than_plain"] = sum(
            e > c["methods"]["nnwarp"]["error"]
            for e, c in refined
            if c["methods"].get("nnwarp", {}).get("error") is not None
        )
    for m in METHODS:
        errs = [
            c["methods"][m]["error"]
            for c in rows
            if c["methods"].get(m, {}).get("error") is not None
        ]
        if errs:
            entry[f"{m}_median"] = float(np.median(errs))
            entry[f"{m}_max"] = float(np.max(errs))
    return entry


def _goals(cases: list[dict]) -> dict:
    """The issue's goals over a set of cases: per warped row, the worst error / linear's
    over every level (goal <= 1/3) and its case, the cases above 1/3 and above linear;
    the refined row's worst error per level against `REFINED_GOAL` and the cases over it."""
    out: dict = {"cases": len(cases)}
    for m in ("nnwarp", "family", "substructured", "chosen"):
        ratio = [
            (c["methods"][m]["error"] / c["methods"]["linear"]["error"], c)
            for c in cases
            if c["methods"].get(m, {}).get("error") is not None
            and c["methods"].get("linear", {}).get("error")
        ]
        if not ratio:
            continue
        worst = max(ratio, key=lambda t: t[0])
        out[m] = {
            "worst_ratio": worst[0],
            "worst_case": _case_name(worst[1]),
            "above_third": sum(r > 1.0 / 3.0 for r, _ in ratio),
            "above_linear": sum(r > 1.0 for r, _ in ratio),
            "cases": len(ratio),
        }
    refined = {}
    for level in sorted({c["level"] for c in cases}):
        errs = [
            (c["methods"]["refined"]["error"], c)
            for c in cases
            if c["level"] == level and c["methods"].get("refined", {}).get("error") is not None
        ]
        if not errs:
            continue
        bound = REFINED_GOAL.get(round(level, 6), 0.05)
        worst = max(errs, key=lambda t: t[0])
        refined[f"{level:g}"] = {
            "worst": worst[0],
            "worst_case": _case_name(worst[1]),
            "goal": bound,
            "over_goal": sum(e > bound for e, _ in errs),
            "cases": len(errs),
        }
    if refined:
        out["refined"] = refined
    return out


def _case_name(c: dict) -> str:
    return f"{c['model']} {c['load']} {100 * c['level']:g}%"


def summarize(cases: list[dict]) -> dict:
    """Per level and over all cases: the goals' figures (see the module docstring);
    "levels" over every case where full FEM converged, "levels_stable" and the second
    half of "goals" over those where the load does not buckle the body either."""
    from scipy.stats import spearmanr

    ok = [c for c in cases if c["full"]["ok"]]
    stable = [c for c in ok if not c["full"].get("buckles", False)]
    out: dict = {
        "cases": len(cases),
        "full_failed": len(cases) - len(ok),
        "buckled": len(ok) - len(stable),
        "buckled_cases": [
            f"{_case_name(c)} (load factor {_factor(c['full'].get('load_factor'), '.3g')})"
            for c in ok
            if c["full"].get("buckles", False)
        ],
        "levels": {},
        "levels_stable": {},
        "goals": {"all": _goals(ok), "stable": _goals(stable)},
        "trained_on_cases": [
            f"{_case_name(c)} ({', '.join(c['trained_on'])})" for c in cases if c.get("trained_on")
        ],
    }
    held_out = [c for c in ok if not c.get("trained_on")]
    if len(held_out) < len(ok):
        out["goals"]["held_out"] = _goals(held_out)
    for key, subset in (("levels", ok), ("levels_stable", stable)):
        for level in sorted({c["level"] for c in subset}):
            rows = [c for c in subset if c["level"] == level]
            out[key][f"{level:g}"] = _level_entry(rows)
    pairs = [
        (r["residual"], r["error"])
        for c in ok
        for r in c["methods"].values()
        if r.get("error") is not None and np.isfinite(r.get("residual", np.nan))
    ]
    estimates = [
        (r["estimate"], r["error"])
        for c in ok
        for r in c["methods"].values()
        if r.get("error") is not None and np.isfinite(r.get("estimate", np.nan))
    ]
    if len(estimates) >= 3:
        est, err = np.array(estimates).T
        out["spearman_estimate_error"] = float(spearmanr(est, err).statistic)
    if len(pairs) >= 3:
        res, err = np.array(pairs).T
        out["spearman_residual_error"] = float(spearmanr(res, err).statistic)
        per = [
            (c["methods"]["nnwarp"]["residual"], c["methods"]["nnwarp"]["error"])
            for c in ok
            if c["methods"].get("nnwarp", {}).get("error") is not None
        ]
        if len(per) >= 3:
            res, err = np.array(per).T
            out["spearman_nnwarp"] = float(spearmanr(res, err).statistic)
    return out


def _goal_lines(goals: dict) -> list[str]:
    """The issue's goals over every case and over the stable ones, as bullet lines."""
    lines = []
    for key, title in (
        ("all", "every case"),
        ("stable", "cases where full FEM does not buckle"),
        ("held_out", "cases whose body and anchors no row's net was trained on"),
    ):
        g = goals.get(key)
        if not g:
            continue
        parts = []
        for m in ("nnwarp", "chosen"):
            if m in g:
                e = g[m]
                parts.append(
                    f"{m} worst error / linear's {e['worst_ratio']:.2f} ({e['worst_case']}),"
                    f" above 1/3 in {e['above_third']} of {e['cases']}, above linear in"
                    f" {e['above_linear']}"
                )
        for level, e in g.get("refined", {}).items():
            parts.append(
                f"refined at {100 * float(level):g}%: worst {100 * e['worst']:.2f}%"
                f" ({e['worst_case']}), over {100 * e['goal']:g}% in {e['over_goal']} of"
                f" {e['cases']}"
            )
        lines.append(f"- over the {g['cases']} {title}: " + "; ".join(parts))
    return [""] + lines if lines else []


def _level_table(levels: dict) -> list[str]:
    lines = [
        "| level | row | cases | worst error / linear's (case) | above linear | above 1/3 of"
        " linear | inverts where full FEM does not | median error | max error |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for level, e in levels.items():
        for m in ("linear", "rotated", "nnwarp", "family", "substructured", "chosen", "refined"):
            if f"{m}_median" not in e:
                continue
            ratio = (
                f"{e[f'{m}_worst_ratio']:.2f} ({e[f'{m}_worst_ratio_case']}) |"
                f" {e[f'{m}_above_linear']} | {e[f'{m}_above_third']} | {e[f'{m}_inverts']}"
                if f"{m}_worst_ratio" in e
                else "- | - | - | -"
            )
            lines.append(
                f"| {100 * float(level):g}% | {m} | {e['cases']} | {ratio} |"
                f" {100 * e[f'{m}_median']:.2f}% | {100 * e[f'{m}_max']:.2f}% |"
            )
    return lines


def markdown(result: dict) -> str:
    """The suite as Markdown: the summary per level, then one row per case."""
    s = result["summary"]
    lines = [
        f"{s['cases']} cases ({s['full_failed']} where full FEM failed, {s.get('buckled', 0)}"
        " where the load buckles the body); Spearman rank"
        f" correlation with the true error over all rows: error estimate"
        f" {s.get('spearman_estimate_error', float('nan')):.3f}, residual"
        f" {s.get('spearman_residual_error', float('nan')):.3f}"
        f" ({s.get('spearman_nnwarp', float('nan')):.3f} over NNWarp's); refined"
        " worse than unrefined NNWarp in "
        + ", ".join(
            f"{e.get('refined_worse_than_plain', '-')} ({100 * float(v):g}%)"
            for v, e in s["levels"].items()
        ),
    ]
    lines += _goal_lines(s.get("goals", {}))
    for key, title in (
        ("levels", "Every case"),
        ("levels_stable", "The cases where full FEM does not buckle"),
    ):
        if not s.get(key):
            continue
        lines += ["", f"{title}:", ""] + _level_table(s[key])
    methods = [m for m in METHODS if any(m in c["methods"] for c in result["cases"])]
    lines += [
        "",
        "| model | load | level | E | "
        + " | ".join(methods)
        + " | NNWarp residual | J < 0.1 (NNWarp / full) | outside coverage | full FEM |",
        "|---|---|---|---|" + "---|" * len(methods) + "---|---|---|---|",
    ]
    for c in result["cases"]:
        cells = []
        for m in methods:
            r = c["methods"].get(m)
            if r is None:
                cells.append("-")
            elif "failed" in r:
                cells.append("failed")
            elif r["error"] is None:
                cells.append("n/a")
            else:
                cells.append(f"{100 * r['error']:.1f}%")
        nn = c["methods"].get("nnwarp", {})
        cov = c["coverage"]
        worst_feature = max(cov, key=cov.get) if cov else None
        covtext = f"{100 * cov[worst_feature]:.0f}% ({worst_feature})" if worst_feature else "-"
        full = c["full"]
        inv = f"{nn.get('inverted', '-')} / {full['inverted'] if full['ok'] else 'failed'}"
        lines.append(
            f"| {c['model']} | {c['load']} | {100 * c['level']:g}% | {c['young']:.4g} | "
            + " | ".join(cells)
            + f" | {nn.get('residual', float('nan')):.3g} | {inv} | {covtext} |"
            + f" {_full_cell(full)} |"
        )
    return "\n".join(lines)


def _full_cell(full: dict) -> str:
    """Full FEM's state in a case row: converged, buckles (with its load factor), failed."""
    if not full["ok"]:
        return f"failed: {full['reason'][:60]}"
    lam = full.get("load_factor")
    if full.get("buckles"):
        return f"buckles (critical load factor {_factor(lam, '.2g')})"
    return "ok" if _factor(lam, ".2g") == "unknown" else f"ok (critical load factor {lam:.2g})"


def _factor(lam: float | None, spec: str) -> str:
    """A critical load factor as text: "unknown" where the stability check gave none
    (None: an inexact verdict, or tension's infinite factor, JSON's null; it was a
    TypeError in the summary at the end of a whole run) or it is not finite."""
    return "unknown" if lam is None or not np.isfinite(lam) else format(lam, spec)


def to_json(result: dict) -> dict:
    """The suite's material, cases and summary (no arrays)."""
    out = {"cases": result["cases"], "summary": result["summary"]}
    return {"material": result["material"], **out} if "material" in result else out


def render_worst(result: dict, meshes: Path, quick: bool, out: Path) -> list[Path]:
    """Per-node error pictures (NNWarp, refined, linear against full FEM) of the worst
    NNWarp cases kept by `run_suite`."""
    from nnwarp.evaluate.render import render_comparison

    by_name = {m.name: m for m in models(meshes, quick)}
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for rank, (i, poses) in enumerate(result["worst"]):
        case = result["cases"][i]
        full = poses.get("full")
        if full is None:
            continue
        mesh = by_name[case["model"]].mesh
        panels = {"full FEM": full}
        values = {}
        for m, label in (("linear", "linear"), ("nnwarp", "NNWarp"), ("refined", "refined")):
            if poses.get(m) is not None:
                panels[label] = poses[m]
                values[label] = np.linalg.norm(poses[m] - full, axis=1)
        values["full FEM"] = np.zeros(mesh.n_nodes)
        path = out / f"worst{rank + 1}_{case['model'].replace(' ', '_')}_{case['load']}.png"
        title = f"{case['model']}, {case['load']}, {100 * case['level']:g}%: |u - u_full| per node"
        written.append(
            render_comparison(mesh, panels, path, title, values=values, value_label="|u - u_full|")
        )
    return written
