"""One net for shapes whose domain graph is isomorphic to the training model's.

The paper's Figs. 9-11: a net trained on a T-shaped beam serves shapes whose domain
graph (a vertex per convex domain, an edge per face-connected pair) is the T's, such as
a Y or an arrow, without substructuring. This study builds each shape with the beam
generator (`nnwarp.mesh.generate.beam_shape`, turned and anchored like the training beam
by `nnwarp.evaluate.accuracy.beam_like`), checks its generator domain graph against the
T's, and measures every net against the same full nonlinear FEM ground truth:

- static: for each field of `nnwarp.evaluate.accuracy.shape_fields` and each fraction
  of the training ramp's top magnitude (as `nnwarp.evaluate.accuracy.static_errors`
  does, but with one ground-truth solve shared by all nets), the relative L2 errors of
  each net's quasi-static NNWarp pose and of the plain linear solve K^-1 f;
- dynamic: full FEM, plain linear and one NNWarp simulator per net side by side from
  rest under a constant -y field (0.4 of the top magnitude), implicit Euler, Rayleigh
  damping, per-frame relative L2 errors. Full FEM damps with its step's tangent
  stiffness by default (`nnwarp.sim.setup.REFERENCE_DAMPING`, argued in
  `nnwarp.evaluate.reference`: rotation invariant, as VegaFEM's implicit Newmark);
  ``damping="rest"`` damps it with K0, as every linear-based method is, which damps a
  turning arm as strain, so the rest-damped body settles in one swing and every
  linear-based method is about 40% off it.
  ``dynamics_fix`` corrects NNWarp's linear dynamics (`nnwarp.sim.dynamics_fix`;
  default "auto": "warp-energy-turn").

`training_t` is the T the T net is trained on (`scripts/make_t_net.sh`); the shapes
evaluated use other resolutions, so other tessellations, than that training mesh.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from nnwarp.data.fields import FieldSpec
from nnwarp.errors import ConvergenceError, ParameterError
from nnwarp.evaluate.accuracy import (
    FULL_FRACTIONS,
    QUICK_FRACTIONS,
    coverage_magnitude,
    shape_fields,
)
from nnwarp.evaluate.metrics import max_relative_displacement, relative_l2, summarize
from nnwarp.evaluate.reference import ReferenceMaterial, build_exact
from nnwarp.fem.assembly import ElasticBody
from nnwarp.fem.materials import material_by_name
from nnwarp.mesh.generate import BEAM_KINDS, beam_shape_domains
from nnwarp.mesh.io import write_mesh
from nnwarp.mesh.load import beam_like
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.nn.mlp import MLP
from nnwarp.sim.dynamics_fix import AUTO
from nnwarp.sim.full import solve_static
from nnwarp.sim.nnwarp import NNWarpSimulator
from nnwarp.sim.run import run_simulation
from nnwarp.sim.setup import REFERENCE_DAMPING
from nnwarp.solvers.newton import NewtonOptions
from nnwarp.substructure.domains import is_isomorphic
from nnwarp.substructure.graph import domain_graph

if TYPE_CHECKING:
    import networkx as nx

Resolution = tuple[int, int, int]

T_RESOLUTION: Resolution = (24, 4, 4)
"""Stem cells of the training T: the resolution of the generated training beam
(``nnwarp data generate --mesh beam``)."""

SHAPES_FULL: tuple[tuple[str, Resolution], ...] = (
    ("T", (30, 5, 5)),
    ("Y", (30, 5, 5)),
    ("arrow", (30, 5, 5)),
    ("cross", (30, 5, 5)),
)
SHAPES_QUICK: tuple[tuple[str, Resolution], ...] = (
    ("T", (12, 2, 2)),
    ("Y", (12, 2, 2)),
    ("arrow", (12, 2, 2)),
    ("cross", (12, 2, 2)),
)

LINEAR = "linear"
"""Method name of the plain linear solve in the results."""


def training_t(resolution: Resolution = T_RESOLUTION) -> tuple[TetMesh, np.ndarray]:
    """The T training model, turned and anchored like the training beam.

    The generator's T (`beam_shape("T")`: stem [-3,3] x [-0.5,0.5]^2, a crossbar one
    stem width thick sticking out 2 on both sides at the free end) after the half turn
    of `beam_like`: the crossbar spans x in [-3,-2], the anchors are the nodes of the
    stem's x = +3 face (the anchored face of the authors' beam).

    Parameters
    ----------
    resolution : (3,) stem cells along x, y, z; arms use the same cell size.

    Returns
    -------
    mesh : TetMesh named "beam_T".
    anchors : (k,) anchored nodes, ``(resolution[1]+1) * (resolution[2]+1)`` of them.
    """
    mesh, anchors = beam_like("T", resolution)
    return TetMesh(mesh.X, mesh.tets, name="beam_T"), anchors


def write_training_t(base: str | Path, resolution: Resolution = T_RESOLUTION) -> str:
    """Write the training T (`training_t`) as TetGen files ``base.node`` / ``base.ele``.

    Its anchors are the nodes with x > 2.999 (`nnwarp data generate --anchors`).

    Parameters
    ----------
    base : path without extension.
    resolution : (3,) stem cells.

    Returns
    -------
    A one-line description (path, nodes, tets, anchors).
    """

    mesh, anchors = training_t(resolution)
    write_mesh(mesh, Path(str(base) + ".node"))
    return f"{base}: {mesh.n_nodes} nodes, {mesh.n_tets} tets, {len(anchors)} anchors"


def shape_domains(kind: str, resolution: Resolution) -> np.ndarray:
    """(m,) generator domain label of every tet of ``beam_like(kind, resolution)``.

    `beam_like` moves the nodes only, so the generator's per-tet labels carry over.
    """

    return np.asarray(beam_shape_domains(kind, resolution=resolution, size=(6.0, 1.0, 1.0)))


def domain_graph_of(kind: str, resolution: Resolution) -> nx.Graph:
    """The generator domain graph of ``beam_like(kind, resolution)``, rooted at its anchors.

    Parameters
    ----------
    kind : a `nnwarp.mesh.generate.BEAM_KINDS` name.
    resolution : (3,) stem cells.

    Returns
    -------
    networkx.Graph of `nnwarp.substructure.graph.domain_graph`, with the graph attribute
    ``"root"``: the domain holding most of the tets that touch an anchor (for the
    generator's shapes, all of them: the stem, or the lower stem of the cross).
    """

    mesh, anchors = beam_like(kind, resolution)
    labels = shape_domains(kind, resolution)
    graph = domain_graph(mesh, labels)
    touch = np.isin(mesh.tets, anchors).any(axis=1)
    graph.graph["root"] = int(np.bincount(labels[touch]).argmax())
    return graph


@dataclass
class ShapeResult:
    """Errors of every method on one shape against full FEM.

    Attributes
    ----------
    kind : generator kind ("T", "Y", "arrow", "cross", ...).
    resolution : (3,) stem cells.
    nodes, tets : mesh size.
    domains : number of generator domains.
    isomorphic : whether the shape's domain graph is isomorphic to the training T's.
    rooted : whether it is, with the anchored domains mapped onto each other.
    static_cases : number of static (field, magnitude) cases with a ground truth.
    max_disp : largest max |u| / r of the static ground truths.
    static : method -> {"count", "mean", "median", "max"} of the static relative L2
        errors; methods are "linear" and the net names.
    dynamic : method -> {"mean", "late_mean", "max"} of the per-frame relative L2
        errors ("late_mean": the second half of the frames).
    frames : dynamic frames.
    failed_static : static cases dropped because full FEM did not converge.
    unconverged : net name -> static cases whose NNWarp fixed point did not converge
        (their error is still counted).
    seconds : wall time of this shape.
    damping, dynamics_fix : the dynamic runs' damping stiffness and NNWarp's fix.
    """

    kind: str
    resolution: Resolution
    nodes: int
    tets: int
    domains: int
    isomorphic: bool
    rooted: bool
    static_cases: int
    max_disp: float
    static: dict[str, dict[str, float]]
    dynamic: dict[str, dict[str, float]]
    frames: int
    failed_static: int = 0
    unconverged: dict[str, int] = field(default_factory=dict)
    seconds: float = 0.0
    damping: str = REFERENCE_DAMPING
    dynamics_fix: str = AUTO


def _nnwarp_sims(
    mesh: TetMesh,
    anchors: np.ndarray,
    nets: Mapping[str, MLP],
    spec: FieldSpec,
    material: ReferenceMaterial,
    dynamics_fix: str = AUTO,
    **stepping: object,
) -> dict[str, NNWarpSimulator]:
    setup = material.setup(mesh, anchors, spec.poisson, spec.field(1.0), **stepping)
    return {name: build_exact("nnwarp", setup, net, dynamics_fix) for name, net in nets.items()}


def static_case(
    mesh: TetMesh,
    anchors: np.ndarray,
    nets: Mapping[str, MLP],
    spec: FieldSpec,
    fractions: Sequence[float] = FULL_FRACTIONS,
    material: ReferenceMaterial | None = None,
    cap: float = 2.0,
    load_steps: int = 2,
) -> list[dict[str, float]]:
    """Static errors of every net and of linear for one field, one shared ground truth.

    The magnitudes and the stopping rule are those of
    `nnwarp.evaluate.accuracy.static_errors`.

    Parameters
    ----------
    mesh : rest mesh.
    anchors : (k,) anchored nodes.
    nets : name -> NNWarp network.
    spec : force field and Poisson's ratio.
    fractions : fractions of the training ramp's top magnitude.
    material : nonlinear material (default Neo-Hookean, E = 1e4, density 1).
    cap : stop after the first ground truth with max |u| / r above this.
    load_steps : load increments of each ground-truth solve.

    Returns
    -------
    One dict per magnitude: "magnitude", "max_disp", a relative L2 error per method
    ("linear" and the net names; NaN where full FEM failed, as is max_disp) and
    "<net> converged" (1.0 or 0.0, whether that net's fixed point converged).
    """
    if not nets:
        raise ParameterError("static_case needs at least one net")
    material = material or ReferenceMaterial()
    sims = _nnwarp_sims(mesh, anchors, nets, spec, material)
    body = ElasticBody(
        mesh,
        material_by_name(material.name, material.young, spec.poisson),
        anchors,
        material.density,
    )
    first = next(iter(sims.values()))
    unit = spec.field(1.0).nodal_forces(mesh.X, body.node_volume)
    top = coverage_magnitude(first, unit, cap)
    options = NewtonOptions(rtol=1e-7, max_iter=40)
    out: list[dict[str, float]] = []
    u_ref, factor = None, None
    a_prev: dict[str, np.ndarray | None] = dict.fromkeys(sims)
    for frac in sorted(fractions):
        f = frac * top * unit
        try:
            u_ref, result = solve_static(
                body, f, u0=u_ref, options=options, factor=factor, load_steps=load_steps
            )
            factor = result.factor
        except ConvergenceError:
            u_ref = None
        row = {"magnitude": float(frac * top)}
        u_lin = first.linear.static_solve(f)
        poses = {LINEAR: u_lin}
        for name, sim in sims.items():
            poses[name], a_prev[name], info = sim.quasi_static(f, a0=a_prev[name])
            row[f"{name} converged"] = float(bool(info["converged"]))
        if u_ref is None:
            row["max_disp"] = float("nan")
            row.update(dict.fromkeys(poses, float("nan")))
        else:
            row["max_disp"] = max_relative_displacement(u_ref, first.frame.radius)
            row.update({k: relative_l2(u, u_ref) for k, u in poses.items()})
        out.append(row)
        if u_ref is None or row["max_disp"] > cap:
            break
    return out


def dynamic_case(
    mesh: TetMesh,
    anchors: np.ndarray,
    nets: Mapping[str, MLP],
    spec: FieldSpec,
    magnitude: float,
    frames: int = 100,
    dt: float = 0.01,
    rayleigh: tuple[float, float] = (0.5, 0.01),
    material: ReferenceMaterial | None = None,
    damping: str = REFERENCE_DAMPING,
    dynamics_fix: str = AUTO,
) -> dict[str, np.ndarray]:
    """Per-frame errors of every net and of linear dynamics against one full FEM run.

    Implicit Euler from rest under the constant field ``spec`` at ``magnitude`` (force
    per unit volume); the setting of `nnwarp.evaluate.accuracy.dynamic_errors`. Full
    FEM damps with the stiffness ``damping``; NNWarp's linear dynamics are corrected by
    ``dynamics_fix``.

    Returns
    -------
    method -> (frames,) relative L2 errors, and "max_disp" -> (frames,) max |u| / r of
    full FEM.
    """
    if frames < 1:
        raise ParameterError(f"frames must be at least 1, got {frames}")
    material = material or ReferenceMaterial()
    kw = {"integrator": "implicit-euler", "dt": dt, "rayleigh": rayleigh, "damping": damping}
    setup = material.setup(mesh, anchors, spec.poisson, spec.field(magnitude), **kw)
    sims: dict[str, object] = {LINEAR: build_exact("linear", setup)}
    nn = _nnwarp_sims(mesh, anchors, nets, spec, material, dynamics_fix, **kw)
    sims.update(nn)
    radius = next(iter(nn.values())).frame.radius if nn else 1.0
    f = setup.forces()

    def poses(sim: object) -> list[np.ndarray]:
        us: list[np.ndarray] = []
        run_simulation(sim, f, frames, after_step=lambda k, b, new, g: us.append(new.u))
        return us

    ref = poses(build_exact("full", setup))
    errors = {
        k: [relative_l2(u, r) for u, r in zip(poses(s), ref, strict=True)] for k, s in sims.items()
    }
    errors["max_disp"] = [max_relative_displacement(r, radius) for r in ref]
    return {k: np.asarray(v) for k, v in errors.items()}


def evaluate_shape(
    kind: str,
    resolution: Resolution,
    nets: Mapping[str, MLP],
    reference: nx.Graph | None = None,
    quick: bool = False,
    frames: int | None = None,
    material: ReferenceMaterial | None = None,
    damping: str = REFERENCE_DAMPING,
    dynamics_fix: str = AUTO,
) -> ShapeResult:
    """Build one shape, check its domain graph against the T's, measure every method.

    Parameters
    ----------
    kind : a `nnwarp.mesh.generate.BEAM_KINDS` name.
    resolution : (3,) stem cells.
    nets : name -> NNWarp network.
    reference : domain graph of the training T; default ``domain_graph_of("T",
        T_RESOLUTION)``.
    quick : the -y field only at two magnitudes (else -y and two fresh directional
        fields at four), dynamic run of 10 frames (else 300, as `run_evaluation`).
    frames : dynamic frames, overriding ``quick``'s choice.
    material : nonlinear material of the ground truth.
    damping, dynamics_fix : the dynamic runs' damping stiffness and NNWarp's fix
        (`dynamic_case`).

    Returns
    -------
    ShapeResult.
    """

    t0 = time.perf_counter()
    material = material or ReferenceMaterial()
    if reference is None:
        reference = domain_graph_of("T", T_RESOLUTION)
    graph = domain_graph_of(kind, resolution)
    mesh, anchors = beam_like(kind, resolution)
    fractions = QUICK_FRACTIONS if quick else FULL_FRACTIONS
    rows: list[dict[str, float]] = []
    for spec in shape_fields(0 if quick else 2):
        rows += static_case(mesh, anchors, nets, spec, fractions, material)
    methods = [LINEAR, *nets]
    ok = [r for r in rows if np.isfinite(r["max_disp"])]
    static = {m: summarize([r[m] for r in ok]) for m in methods}

    gravity = shape_fields(0)[0]
    name, net = next(iter(nets.items()))
    sim = _nnwarp_sims(mesh, anchors, {name: net}, gravity, material)[name]
    unit = gravity.field(1.0).nodal_forces(mesh.X, sim.linear.body.node_volume)
    magnitude = 0.4 * coverage_magnitude(sim, unit)  # the dynamic load of run_evaluation
    n_frames = frames if frames is not None else (10 if quick else 300)
    dyn = dynamic_case(
        mesh,
        anchors,
        nets,
        gravity,
        magnitude,
        n_frames,
        material=material,
        damping=damping,
        dynamics_fix=dynamics_fix,
    )
    dynamic = {
        m: {
            "mean": float(dyn[m].mean()),
            "late_mean": float(dyn[m][n_frames // 2 :].mean()),
            "max": float(dyn[m].max()),
        }
        for m in methods
    }
    return ShapeResult(
        kind=kind,
        resolution=tuple(int(r) for r in resolution),  # type: ignore[arg-type]
        nodes=mesh.n_nodes,
        tets=mesh.n_tets,
        domains=graph.number_of_nodes(),
        isomorphic=bool(is_isomorphic(graph, reference)),
        rooted=bool(is_isomorphic(graph, reference, rooted=True)),
        static_cases=len(ok),
        max_disp=float(max((r["max_disp"] for r in ok), default=float("nan"))),
        static=static,
        dynamic=dynamic,
        frames=n_frames,
        failed_static=len(rows) - len(ok),
        unconverged={k: sum(r[f"{k} converged"] == 0.0 for r in rows) for k in nets},
        seconds=time.perf_counter() - t0,
        damping=damping,
        dynamics_fix=dynamics_fix,
    )


def run_isomorphism_study(
    nets: Mapping[str, MLP],
    shapes: Sequence[tuple[str, Resolution]] | None = None,
    quick: bool = False,
    frames: int | None = None,
    material: ReferenceMaterial | None = None,
    say: Callable[[str], None] | None = None,
    damping: str = REFERENCE_DAMPING,
    dynamics_fix: str = AUTO,
    on_shape: Callable[[ShapeResult], None] | None = None,
) -> list[ShapeResult]:
    """The study of the module docstring over several shapes.

    Parameters
    ----------
    nets : name -> NNWarp network, e.g. {"beam net": ..., "T net": ...}.
    shapes : (kind, resolution) pairs; default `SHAPES_QUICK` or `SHAPES_FULL`.
    quick : small fields and runs (see `evaluate_shape`).
    frames : dynamic frames, overriding ``quick``'s choice.
    material : nonlinear material of the ground truth.
    say : called with one line per finished shape.
    damping, dynamics_fix : the dynamic runs' damping stiffness and NNWarp's fix
        (`dynamic_case`).
    on_shape : called with each shape's result once it is done, before its ``say``
        line (what an interrupted ``nnwarp isomorphism`` keeps).

    Returns
    -------
    list of ShapeResult, one per shape, in order.
    """
    if not nets:
        raise ParameterError("the isomorphism study needs at least one net")
    if LINEAR in nets:
        raise ParameterError(f"{LINEAR!r} is reserved for the plain linear solve; rename that net")
    shapes = (SHAPES_QUICK if quick else SHAPES_FULL) if shapes is None else shapes
    reference = domain_graph_of("T", T_RESOLUTION)
    out = []
    for kind, res in shapes:
        r = evaluate_shape(
            kind, res, nets, reference, quick, frames, material, damping, dynamics_fix
        )
        out.append(r)
        if on_shape is not None:
            on_shape(r)
        if say is not None:
            say(f"{kind} {res}: {r.tets} tets, {r.seconds:.1f} s")
    return out


def parse_shapes(text: str) -> list[tuple[str, Resolution]]:
    """Shapes from a command-line list such as ``"T:30x5x5,Y:24x4x4"``.

    Parameters
    ----------
    text : comma-separated ``kind:AxBxC`` items, a `nnwarp.mesh.generate.BEAM_KINDS`
        name and its stem cells.

    Returns
    -------
    list of (kind, (A, B, C)).

    Raises
    ------
    ParameterError
        On an unknown kind or a malformed item.
    """

    out: list[tuple[str, Resolution]] = []
    for item in (t.strip() for t in text.split(",")):
        kind, _, res = item.partition(":")
        try:
            cells = tuple(int(v) for v in res.split("x"))
        except ValueError:
            cells = ()
        if kind not in BEAM_KINDS or len(cells) != 3 or min(cells) < 1:
            raise ParameterError(
                f"shape {item!r} must be KIND:AxBxC with KIND one of {BEAM_KINDS} and"
                " A, B, C positive cell counts, e.g. Y:30x5x5"
            )
        out.append((kind, cells))  # type: ignore[arg-type]
    return out


def _pct(x: float) -> str:
    return "n/a" if not np.isfinite(x) else f"{100 * x:.1f}%"


def markdown_table(results: Sequence[ShapeResult]) -> str:
    """Markdown table of `run_isomorphism_study`: one row per shape and method.

    Columns: shape (kind and stem cells), tets, domains, whether the domain graph is
    isomorphic to the T's ("yes", "rooted" when the anchored domains also correspond,
    "no"), method, static mean and max relative L2 error, dynamic mean over all frames
    and over the second half of the frames.
    """
    lines = [
        "| shape | tets | domains | graph ≅ T | method | static mean | static max"
        " | dynamic mean | dynamic 2nd half |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        shape = f"{r.kind} {'x'.join(str(v) for v in r.resolution)}"
        iso = "rooted" if r.rooted else "yes" if r.isomorphic else "no"
        for m, s in r.static.items():
            d = r.dynamic[m]
            lines.append(
                f"| {shape} | {r.tets} | {r.domains} | {iso} | {m} |"
                f" {_pct(s['mean'])} | {_pct(s['max'])} | {_pct(d['mean'])} |"
                f" {_pct(d['late_mean'])} |"
            )
    return "\n".join(lines)


def to_json(results: Sequence[ShapeResult]) -> dict:
    """JSON-ready dict {"shapes": [ShapeResult as dict, ...]}."""
    return {"shapes": [asdict(r) for r in results]}


__all__ = [
    "LINEAR",
    "SHAPES_FULL",
    "SHAPES_QUICK",
    "T_RESOLUTION",
    "ShapeResult",
    "domain_graph_of",
    "dynamic_case",
    "evaluate_shape",
    "markdown_table",
    "parse_shapes",
    "run_isomorphism_study",
    "shape_domains",
    "static_case",
    "to_json",
    "training_t",
    "write_training_t",
]
