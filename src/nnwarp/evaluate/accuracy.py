"""Accuracy of NNWarp against full nonlinear FEM, static and dynamic.

Static cases. For a mesh, its anchors, a net and a force field (`FieldSpec`) at a list
of magnitudes, three displacements are compared at each magnitude:

- ground truth: the nonlinear equilibrium f_int(u) = f under the *applied* force f
  (`nnwarp.sim.full.solve_static`, warm-started from the previous magnitude);
- NNWarp: the quasi-static pose, the fixed point a = K^-1 R(a)^T f warped by the net.
  At the fixed point R_i (K a)_i = f_i, so the training target (f_int(u) = R K a, see
  `nnwarp.data.poses`) and this ground truth coincide (`NNWarpSimulator.quasi_static`,
  under-relaxed and warm-started from the previous magnitude);
- linear: K^-1 f.

Magnitudes span the training coverage the way the data generator does: fractions of
``overshoot * m_cap`` with m_cap the magnitude at which the plain linear pose reaches
``max |a| / r = cap`` (PoseConfig: overshoot 1.5, cap 2), stopping after the first pose
whose ground truth passes the cap.

Dynamic cases. NNWarp, plain linear and full FEM simulators with the same material,
integrator and Rayleigh damping run side by side under one field; the per-frame relative
L2 errors against full FEM and their means are reported. A run that blows up or fails
(`STEP_FAILURES`) ends the evaluation of that method only: its frame and reason are
recorded, and its errors from that frame on are NaN (when full FEM, the reference, fails,
every method's errors from then on).

`run_evaluation` gathers held-out beam fields, other beam-like shapes, a dynamic run and
(optionally) the trajectory study of `nnwarp.evaluate.trajectory`; `markdown_table`
prints its summary.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from nnwarp.data.dataset import Dataset
from nnwarp.data.fields import FieldSpec, angles_to_direction, sample_fields
from nnwarp.data.runner import load_dataset_mesh
from nnwarp.errors import (
    ConvergenceError,
    FactorizationError,
    ParameterError,
    SimulationError,
)
from nnwarp.evaluate.metrics import max_relative_displacement, relative_l2, summarize
from nnwarp.evaluate.reference import ReferenceMaterial, build_exact
from nnwarp.evaluate.trajectory import trajectory_study
from nnwarp.files import check_output_folder
from nnwarp.mesh.anchors import anchors_from_file, anchors_where
from nnwarp.mesh.generate import box_beam
from nnwarp.mesh.io import read_mesh
from nnwarp.mesh.load import beam_like
from nnwarp.mesh.shipped import find_mesh
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.nn.mlp import MLP
from nnwarp.sim.full import solve_static
from nnwarp.sim.nnwarp import NNWarpSimulator
from nnwarp.sim.registry import build
from nnwarp.sim.run import run_simulation
from nnwarp.sim.simulator import BuildOptions
from nnwarp.solvers.newton import NewtonOptions

AUTHORS_BEAM = "nnwarp-authors/dummybar.1"
"""The authors' beam, found by `nnwarp.mesh.shipped.find_mesh` (shipped in the package)."""

# Fractions of the training ramp's top magnitude (overshoot * m_cap) that are evaluated.
FULL_FRACTIONS = (0.2, 0.45, 0.7, 0.95)
QUICK_FRACTIONS = (0.3, 0.8)


@dataclass
class StaticRow:
    """One static comparison (one field at one magnitude).

    Attributes
    ----------
    group, case : what the row belongs to (e.g. "beam test split", "field 17").
    kind : "directional" or "circular".
    poisson : Poisson's ratio.
    magnitude : force per unit volume.
    max_disp : max_i |u_i| / r of the ground truth.
    err_linear, err_nnwarp : relative L2 errors against the ground truth (NaN if the
        ground truth failed).
    fixed_point : "plain" (quasi_static converged), "relaxed" (the under-relaxed
        iteration was needed) or "failed".
    newton_iterations : Newton iterations of the ground-truth solve.
    """

    group: str
    case: str
    kind: str
    poisson: float
    magnitude: float
    max_disp: float
    err_linear: float
    err_nnwarp: float
    fixed_point: str
    newton_iterations: int


def coverage_magnitude(
    sim: NNWarpSimulator, unit_forces: np.ndarray, cap: float = 2.0, overshoot: float = 1.5
) -> float:
    """Top magnitude of the training ramp: overshoot * m_cap (see module docstring).

    Parameters
    ----------
    sim : simulator of the mesh (its static linear solve is used).
    unit_forces : (n,3) nodal forces of the field at magnitude 1.
    cap : max |a| / r at m_cap.
    overshoot : PoseConfig.overshoot.
    """
    peak = max_relative_displacement(sim.linear.static_solve(unit_forces), sim.frame.radius)
    if not peak > 0:
        raise ParameterError("the force field produces no displacement on the free nodes")
    return overshoot * cap / peak


def static_errors(
    mesh: TetMesh,
    anchors: np.ndarray,
    net: MLP,
    spec: FieldSpec,
    fractions: tuple[float, ...] = FULL_FRACTIONS,
    material: ReferenceMaterial | None = None,
    group: str = "",
    case: str = "",
    cap: float = 2.0,
    load_steps: int = 2,
) -> list[StaticRow]:
    """Linear and NNWarp static errors against full FEM for one field (module docstring).

    Parameters
    ----------
    mesh : rest mesh.
    anchors : (k,) anchored nodes.
    net : NNWarp network.
    spec : force field and Poisson's ratio.
    fractions : increasing fractions of the training ramp's top magnitude.
    material : nonlinear material (default Neo-Hookean, E = 1e4, density 1).
    group, case : labels copied into the rows.
    cap : stop after the first ground truth with max |u| / r above this.
    load_steps : load increments of each ground-truth solve.

    Returns
    -------
    list of StaticRow, one per evaluated magnitude.
    """
    material = material or ReferenceMaterial()
    setup = material.setup(mesh, anchors, spec.poisson, spec.field(1.0))
    sim = build_exact("nnwarp", setup, net)
    body = setup.body.elastic_body()
    unit = spec.field(1.0).nodal_forces(mesh.X, body.node_volume)
    top = coverage_magnitude(sim, unit, cap)
    options = NewtonOptions(rtol=1e-7, max_iter=40)
    rows: list[StaticRow] = []
    u_ref, a_prev, factor = None, None, None
    for frac in sorted(fractions):
        f = frac * top * unit
        try:
            u_ref, result = solve_static(
                body, f, u0=u_ref, options=options, factor=factor, load_steps=load_steps
            )
            factor, iters = result.factor, int(result.iterations)
        except ConvergenceError:
            u_ref, iters = None, -1
        u_nn, a, info = sim.quasi_static(f, a0=a_prev)
        how = "plain" if info["omega"] == 1.0 else "relaxed"
        if not info["converged"]:
            how = "failed"
        a_prev = a
        u_lin = sim.linear.static_solve(f)
        if u_ref is None:
            err_l = err_n = disp = float("nan")
        else:
            err_l, err_n = relative_l2(u_lin, u_ref), relative_l2(u_nn, u_ref)
            disp = max_relative_displacement(u_ref, sim.frame.radius)
        rows.append(
            StaticRow(
                group, case, spec.kind, spec.poisson, frac * top, disp, err_l, err_n, how, iters
            )
        )
        if u_ref is None or disp > cap:
            break
    return rows


def static_poses(
    mesh: TetMesh,
    anchors: np.ndarray,
    net: MLP,
    spec: FieldSpec,
    magnitude: float,
    material: ReferenceMaterial | None = None,
) -> dict[str, np.ndarray]:
    """(n,3) full FEM, NNWarp and linear static displacements for one load (for renders).

    Returns
    -------
    {"full FEM": u_ref, "NNWarp": u_nn, "linear": u_lin}.
    """
    material = material or ReferenceMaterial()
    setup = material.setup(mesh, anchors, spec.poisson, spec.field(1.0))
    sim = build_exact("nnwarp", setup, net)
    body = setup.body.elastic_body()
    f = spec.field(magnitude).nodal_forces(mesh.X, body.node_volume)
    u_ref, _ = solve_static(body, f, options=NewtonOptions(rtol=1e-7, max_iter=40), load_steps=4)
    u_nn, a, _ = sim.quasi_static(f)
    return {"full FEM": u_ref, "NNWarp": u_nn, "linear": sim.linear.static_solve(f)}


def load_beam(dataset: str | Path | None = None) -> tuple[TetMesh, np.ndarray, str]:
    """The training beam: the dataset's mesh if a dataset is given, else the authors'
    beam, else a box beam.

    Parameters
    ----------
    dataset : dataset folder; its mesh and anchors are found as
        `nnwarp.data.runner.load_dataset_mesh` finds them (from any working directory).

    Returns
    -------
    mesh, anchors (k,), a description.

    Raises
    ------
    DatasetError
        If a dataset is given and its mesh cannot be found (never the default beam
        instead); the message names the dataset and the mesh path it records.
    """
    if dataset is not None:
        return load_dataset_mesh(dataset)
    beam = find_mesh(AUTHORS_BEAM)
    if beam is not None:
        mesh = read_mesh(beam, name="beam")
        dofs = Path(str(beam) + ".constraint.txt")
        return mesh, anchors_from_file(dofs, mesh), str(beam)
    mesh = box_beam(size=(6.0, 1.0, 1.0), resolution=(24, 4, 4), name="beam")
    return mesh, anchors_where(mesh, "x > 2.9"), "generated box beam 24x4x4"


def heldout_fields(
    dataset: str | Path | None,
    anchor_centroid: np.ndarray,
    n_test: int | None,
    n_fresh: int,
    n_flipped: int,
    seed: int = 20240,
) -> list[tuple[str, str, FieldSpec]]:
    """Held-out beam fields as (group, case, spec).

    - "beam test split": the dataset's test-split fields (first ``n_test``, all if None);
    - "beam fresh dir.": directional fields drawn like the training ones from another
      seed (same octant of directions, new angles and Poisson ratios);
    - "beam tension dir.": fresh directions with the x component negated, so the force
      pulls away from the anchored +x face: outside the training directions.
    """
    out: list[tuple[str, str, FieldSpec]] = []
    if dataset is not None:
        data = Dataset(dataset, verify=False)
        test, fields = data.part("splits").get("test", []), data.part("fields")
        for fid in test if n_test is None else test[:n_test]:
            out.append(("beam test split", f"field {fid}", FieldSpec(**fields[fid])))
    rng = np.random.default_rng(seed)
    fresh = sample_fields(n_fresh + n_flipped, rng, anchor_centroid, circular_fraction=0.0)
    for k, spec in enumerate(fresh):
        if k < n_fresh:
            out.append(("beam fresh dir.", f"fresh {k}", spec))
        else:
            d = (-spec.direction[0], spec.direction[1], spec.direction[2])
            out.append(
                (
                    "beam tension dir.",
                    f"tension {k}",
                    FieldSpec(spec.kind, d, spec.center, spec.poisson),
                )
            )
    return out


SHAPES_FULL: tuple[tuple[str, tuple[int, int, int]], ...] = (
    ("box", (30, 5, 5)),
    ("tapered", (24, 4, 4)),
    ("twisted", (24, 4, 4)),
    ("bent", (24, 4, 4)),
    ("L", (24, 4, 4)),
)
SHAPES_QUICK: tuple[tuple[str, tuple[int, int, int]], ...] = (
    ("box", (18, 3, 3)),
    ("tapered", (18, 3, 3)),
    ("twisted", (18, 3, 3)),
    ("bent", (18, 3, 3)),
)


def shape_fields(n_extra: int, seed: int = 7) -> list[FieldSpec]:
    """Gravity-like -y field (Poisson 0.3) plus ``n_extra`` fresh directional fields."""
    center = (3.0, 0.0, 0.0)
    specs = [FieldSpec("directional", (0.0, -1.0, 0.0), center, 0.3)]
    rng = np.random.default_rng(seed)
    for _ in range(n_extra):
        alpha, beta = rng.uniform(0.0, np.pi / 2, size=2)
        nu = float(rng.uniform(0.2, 0.45))
        specs.append(FieldSpec("directional", angles_to_direction(alpha, beta), center, nu))
    return specs


@dataclass
class DynamicResult:
    """Per-frame errors of a dynamic run against full FEM.

    Attributes
    ----------
    case : description.
    frames : number of frames.
    dt : time step.
    err_nnwarp, err_linear : (frames,) per-frame relative L2 errors; NaN from the frame
        at which the method or full FEM failed.
    max_disp : (frames,) max |u| / r of full FEM per frame (NaN after it failed).
    seconds : wall time of each simulator {"full", "nnwarp", "linear", "fixed"} (NaN for
        a run that failed).
    err_fixed : (frames,) errors of NNWarp with the dynamics fix `FIX` (None: not run).
    diverged : the runs that failed, by the keys of ``seconds``: {"frame": 0-based index
        of the failed frame, "reason": the error's type and message}. "full" is the
        reference: no errors from its frame on.
    """

    case: str
    frames: int
    dt: float
    err_nnwarp: np.ndarray
    err_linear: np.ndarray
    max_disp: np.ndarray
    seconds: dict[str, float] = field(default_factory=dict)
    err_fixed: np.ndarray | None = None
    diverged: dict[str, dict] = field(default_factory=dict)

    @property
    def mean_nnwarp(self) -> float:
        return float(np.mean(self.err_nnwarp))

    @property
    def mean_linear(self) -> float:
        return float(np.mean(self.err_linear))

    @property
    def late_mean_nnwarp(self) -> float:
        """Mean NNWarp error over the second half of the frames (after the start-up,
        where the reference is near zero and a relative error is dominated by any
        offset the net produces at rest)."""
        return float(np.mean(self.err_nnwarp[self.frames // 2 :]))

    @property
    def late_mean_linear(self) -> float:
        return float(np.mean(self.err_linear[self.frames // 2 :]))

    def as_dict(self) -> dict:
        done = self.max_disp[np.isfinite(self.max_disp)]
        return {
            "late_mean_err_nnwarp": self.late_mean_nnwarp,
            "late_mean_err_linear": self.late_mean_linear,
            "case": self.case,
            "frames": self.frames,
            "dt": self.dt,
            "mean_err_nnwarp": self.mean_nnwarp,
            "mean_err_linear": self.mean_linear,
            "final_err_nnwarp": float(self.err_nnwarp[-1]),
            "final_err_linear": float(self.err_linear[-1]),
            "max_disp": float(done.max()) if done.size else float("nan"),
            "err_nnwarp": self.err_nnwarp.tolist(),
            "err_linear": self.err_linear.tolist(),
            "seconds": self.seconds,
            "diverged": self.diverged,
            **self._fixed(),
        }

    def _fixed(self) -> dict:
        if self.err_fixed is None:
            return {}
        e = self.err_fixed
        return {
            "fix": FIX,
            "mean_err_fixed": float(np.mean(e)),
            "late_mean_err_fixed": float(np.mean(e[self.frames // 2 :])),
            "final_err_fixed": float(e[-1]),
            "err_fixed": e.tolist(),
        }


FIX = "warp-inertia"
"""The dynamics fix of the dynamic run's extra NNWarp row (`nnwarp.sim.dynamics_fix`)."""

STEP_FAILURES = (SimulationError, ConvergenceError, FactorizationError)
"""What ends one simulator's dynamic run without ending the evaluation: a blow-up found by
`run_simulation` (non-finite state, runaway energy or displacement), a failed Newton solve
of full FEM's step, a failed factorization. Other errors (and Ctrl-C) propagate."""


def _series(poses: list[np.ndarray], ref: list[np.ndarray], frames: int, fn) -> np.ndarray:
    """(frames,) ``fn(u, r)`` per frame where both runs got there, NaN after.

    Parameters
    ----------
    poses, ref : (n,3) displacements of the frames each run computed.
    frames : frames asked for.
    fn : ``fn(u, r) -> float``.
    """
    out = np.full(frames, np.nan)
    for k, (u, r) in enumerate(zip(poses, ref, strict=False)):
        out[k] = fn(u, r)
    return out


def dynamic_errors(
    mesh: TetMesh,
    anchors: np.ndarray,
    net: MLP,
    spec: FieldSpec,
    magnitude: float,
    frames: int = 100,
    dt: float = 0.01,
    rayleigh: tuple[float, float] = (0.5, 0.01),
    material: ReferenceMaterial | None = None,
    case: str = "",
) -> DynamicResult:
    """NNWarp (plain and with the dynamics fix `FIX`) and plain linear dynamics against
    full FEM, implicit Euler, from rest.

    Parameters
    ----------
    mesh, anchors, net, spec : as in `static_errors`.
    magnitude : constant force per unit volume of the field.
    frames : number of time steps.
    dt : time step (s).
    rayleigh : (alpha, beta) damping shared by all three simulators.
    material : nonlinear material of full FEM (and the linear constants).
    case : label.

    Returns
    -------
    DynamicResult; a run that fails (`STEP_FAILURES`) is in its ``diverged``, and its
    errors (every method's, when it is full FEM) are NaN from the failed frame on.
    """
    material = material or ReferenceMaterial()
    nu = spec.poisson
    setup = material.setup(mesh, anchors, nu, spec.field(magnitude), "implicit-euler", dt, rayleigh)
    sims = {k: build_exact(k, setup, net) for k in ("full", "nnwarp", "linear")}
    sims["fixed"] = build(
        "nnwarp", setup, BuildOptions(net=net, net_dtype="float64", dynamics_fix=FIX)
    )
    f = setup.forces()
    poses: dict[str, list[np.ndarray]] = {}
    seconds: dict[str, float] = {}
    diverged: dict[str, dict] = {}
    for k, s in sims.items():
        us: list[np.ndarray] = []
        try:
            run = run_simulation(
                s, f, frames, after_step=lambda i, b, new, g, us=us: us.append(new.u)
            )
            seconds[k] = float(run.seconds.sum())
        except STEP_FAILURES as exc:  # the frames before it were appended to us
            seconds[k] = float("nan")
            diverged[k] = {"frame": len(us), "reason": f"{type(exc).__name__}: {exc}"}
        poses[k] = us
    radius = sims["nnwarp"].frame.radius
    ref = poses["full"]
    err = {k: _series(poses[k], ref, frames, relative_l2) for k in ("nnwarp", "linear", "fixed")}
    disp = _series(ref, ref, frames, lambda u, r: max_relative_displacement(r, radius))
    return DynamicResult(
        case,
        frames,
        dt,
        err["nnwarp"],
        err["linear"],
        disp,
        seconds,
        err["fixed"],
        diverged,
    )


def _summary_row(name: str, rows: list[StaticRow]) -> dict:
    lin = summarize([r.err_linear for r in rows])
    nn = summarize([r.err_nnwarp for r in rows])
    disp = [r.max_disp for r in rows if np.isfinite(r.max_disp)]
    return {
        "name": name,
        "cases": len(rows),
        "linear_mean": lin["mean"],
        "nnwarp_mean": nn["mean"],
        "nnwarp_median": nn["median"],
        "nnwarp_max": nn["max"],
        "max_disp_range": [float(min(disp)), float(max(disp))] if disp else [],
        "relaxed": sum(r.fixed_point == "relaxed" for r in rows),
        "failed": sum(r.fixed_point == "failed" for r in rows),  # (their poses are in the errors)
    }


def _warn_unless_trained_on(net: MLP, data: Dataset, net_name: str) -> None:
    """Warn when ``data`` is not among the datasets the net's ``dataset_checksum``
    metadata names (its test split is then no held-out data of the net), or when the
    net has no such metadata (nothing to check)."""
    trained = net.metadata.get("dataset_checksum")
    if trained is None:
        warnings.warn(
            f"{net_name} has no dataset_checksum metadata: whether {data.folder} is the"
            " dataset it was trained on cannot be checked",
            stacklevel=3,
        )
        return
    if "sha256:" + data.checksum not in ([trained] if isinstance(trained, str) else trained):
        warnings.warn(
            f"{data.folder} is not the dataset {net_name} was trained on (its checksum is"
            " not in the net's dataset_checksum): its test-split fields are not held-out"
            " fields of this net",
            stacklevel=3,
        )


def _static_summary(rows: list[StaticRow]) -> list[dict]:
    """`run_evaluation`'s summary rows: one per group of static cases and, where there
    are shapes, one of all of them."""
    groups: dict[str, list[StaticRow]] = {}
    for r in rows:
        groups.setdefault(r.group, []).append(r)
    summary = [_summary_row(name, rs) for name, rs in groups.items()]
    shape_rows = [r for r in rows if r.group.startswith("shape")]
    if shape_rows:
        summary.append(_summary_row("all shapes", shape_rows))
    return summary


def run_evaluation(
    net: MLP,
    dataset: str | Path | None = None,
    out: str | Path | None = None,
    quick: bool = False,
    trajectory: bool | None = None,
    material: ReferenceMaterial | None = None,
    progress: bool = False,
    net_name: str = "the net",
    on_part: Callable[[dict], None] | None = None,
) -> dict:
    """The whole evaluation: held-out beam fields, other shapes, a dynamic run and the
    trajectory study; renders and plots into ``out``.

    Parameters
    ----------
    net : the NNWarp network.
    dataset : dataset folder of the net (its test split and mesh), or None. A warning
        says when it is not among the datasets of the net's ``dataset_checksum``
        metadata (or when the net has none).
    out : output folder for PNGs, or None for none.
    quick : a small version (fewer fields, coarser shapes, shorter runs).
    trajectory : run the Fig. 15 study; default ``not quick``.
    material : nonlinear material of the ground truth.
    progress : print one line per finished part.
    net_name : what the warnings call the net (e.g. its file).
    on_part : called with the result so far after each part (each static case, with the
        summary of those done; the dynamic run; the renders): what an interrupted
        ``nnwarp evaluate`` keeps.

    Returns
    -------
    dict with "beam" (mesh description), "static" (list of StaticRow dicts), "summary"
    (list of group rows), "dynamic" (DynamicResult dict), "trajectory" (or None),
    "renders" (PNG paths) and "seconds".
    """
    from nnwarp.evaluate.render import render_comparison

    material = material or ReferenceMaterial()
    trajectory = (not quick) if trajectory is None else trajectory
    t_start = time.perf_counter()
    outdir = check_output_folder(out, "out") if out is not None else None
    if dataset is not None:
        _warn_unless_trained_on(net, Dataset(dataset, verify=False), net_name)
    mesh, anchors, beam_name = load_beam(dataset)
    fractions = QUICK_FRACTIONS if quick else FULL_FRACTIONS
    centroid = mesh.X[anchors].mean(axis=0)

    def say(msg: str) -> None:
        if progress:
            print(f"[{time.perf_counter() - t_start:6.1f} s] {msg}", flush=True)

    rows: list[StaticRow] = []
    result: dict = {
        "beam": {"mesh": beam_name, "nodes": mesh.n_nodes, "tets": mesh.n_tets},
        "material": asdict(material),
        "net": net_name,  # (the JSON named no net: two nets' evaluations read alike)
        "quick": quick,
        "static": [],
        "summary": [],
    }

    def done(**part: object) -> None:
        result.update(part)
        if on_part is not None:
            on_part(result)

    def static(more: list[StaticRow]) -> None:  # the static cases so far, summarized
        rows.extend(more)
        done(static=[asdict(r) for r in rows], summary=_static_summary(rows))

    fields = heldout_fields(
        dataset, centroid, 3 if quick else None, 1 if quick else 4, 1 if quick else 2
    )
    for group, case, spec in fields:
        static(static_errors(mesh, anchors, net, spec, fractions, material, group, case))
    say(f"beam: {len(fields)} held-out fields")
    shapes = SHAPES_QUICK if quick else SHAPES_FULL
    specs = shape_fields(0 if quick else 1)
    for kind, res in shapes:
        smesh, sanchors = beam_like(kind, res)
        for k, spec in enumerate(specs):
            static(
                static_errors(
                    smesh,
                    sanchors,
                    net,
                    spec,
                    fractions,
                    material,
                    f"shape {kind}",
                    f"{smesh.name} f{k}",
                )
            )
        say(f"shape {kind}: {smesh.n_tets} tets")

    gravity = FieldSpec("directional", (0.0, -1.0, 0.0), tuple(centroid), 0.3)
    sim = build_exact("nnwarp", material.setup(mesh, anchors, 0.3), net)
    unit = gravity.field(1.0).nodal_forces(mesh.X, sim.linear.body.node_volume)
    magnitude = 0.4 * coverage_magnitude(sim, unit)
    dyn = dynamic_errors(
        mesh,
        anchors,
        net,
        gravity,
        magnitude,
        frames=30 if quick else 300,
        material=material,
        case=f"beam, -y field {magnitude:.3g}/vol, implicit Euler dt 0.01, Rayleigh (0.5, 0.01)",
    )
    done(dynamic=dyn.as_dict())
    say(f"dynamic: {dyn.frames} frames")

    renders: list[str] = []
    traj = None
    if outdir is not None:
        spec = FieldSpec("directional", (0.0, -1.0, 0.0), tuple(centroid), 0.3)
        poses = static_poses(mesh, anchors, net, spec, 0.9 * magnitude / 0.4, material)
        path = outdir / "beam_static.png"
        title = f"{beam_name}: -y load, {material.name}"  # (it said Neo-Hookean for any)
        render_comparison(mesh, poses, path, title=title)
        renders.append(str(path))
        smesh, sanchors = beam_like("twisted", (24, 4, 4) if not quick else (18, 3, 3))
        ssim = build_exact("nnwarp", material.setup(smesh, sanchors, 0.3), net)
        sunit = spec.field(1.0).nodal_forces(smesh.X, ssim.linear.body.node_volume)
        smag = 0.6 * coverage_magnitude(ssim, sunit)
        path = outdir / "twisted_static.png"
        poses = static_poses(smesh, sanchors, net, spec, smag, material)
        render_comparison(smesh, poses, path, title=f"{smesh.name}: -y load")
        renders.append(str(path))
        done(renders=renders)
        say("renders")
    if trajectory:
        traj = trajectory_study(
            mesh,
            anchors,
            net,
            magnitude=magnitude,
            material=material,
            png=None if outdir is None else outdir / "trajectory.png",
        )
        say("trajectory")
    return {
        **result,  # every key of the partial result, the net's name among them
        "trajectory": traj,
        "renders": renders,
        "seconds": time.perf_counter() - t_start,
    }


def _pct(x: float | None) -> str:
    """``x`` as a percentage; "n/a" for a non-finite one (None: a null of the JSON)."""
    return "n/a" if x is None or not np.isfinite(x) else f"{100 * x:.1f}%"


def markdown_table(results: dict) -> str:
    """Markdown summary of `run_evaluation`'s result: one row per group of static cases
    and one for the dynamic run (relative L2 errors against full FEM)."""
    lines = [
        "| cases | n | max \\|u\\|/r | linear mean | NNWarp mean | NNWarp median | NNWarp max"
        " | fixed point relaxed / failed |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for s in results["summary"]:
        rng = s["max_disp_range"]
        disp = f"{rng[0]:.2f}-{rng[1]:.2f}" if rng else "n/a"
        lines.append(
            f"| {s['name']} | {s['cases']} | {disp} | {_pct(s['linear_mean'])} |"
            f" {_pct(s['nnwarp_mean'])} | {_pct(s['nnwarp_median'])} | {_pct(s['nnwarp_max'])}"
            f" | {s['relaxed']} / {s.get('failed', 0)} |"
        )
    d = results.get("dynamic")
    if d:
        div = d.get("diverged") or {}

        def cell(method: str, value: float) -> str:
            if method in div:
                return f"diverged at frame {div[method]['frame']}"
            return _pct(value)

        label = f"dynamic ({d['frames']} frames)"
        if "full" in div:
            label += f", full FEM failed at frame {div['full']['frame']}"
        e = np.asarray(d["err_nnwarp"], dtype=float)  # a null of the JSON as NaN
        spread = ["-", "-"] if "nnwarp" in div else [_pct(np.median(e)), _pct(e.max())]
        peak = d["max_disp"]
        peak = f"{peak:.2f} (peak)" if peak is not None and np.isfinite(peak) else "n/a"
        lines.append(
            f"| {label} | {d['frames']} | {peak} |"
            f" {cell('linear', d['mean_err_linear'])} | {cell('nnwarp', d['mean_err_nnwarp'])} |"
            f" {spread[0]} | {spread[1]} | - |"
        )
        lines.append(
            f"| dynamic, 2nd half of frames | {d['frames'] - d['frames'] // 2} | - |"
            f" {cell('linear', d['late_mean_err_linear'])} |"
            f" {cell('nnwarp', d['late_mean_err_nnwarp'])} | - | - | - |"
        )
        if "mean_err_fixed" in d:
            e = np.asarray(d["err_fixed"], dtype=float)
            if "fixed" in div:
                means, spread = cell("fixed", np.nan), ["-", "-"]
            else:
                means = f"{_pct(d['mean_err_fixed'])} / {_pct(d['late_mean_err_fixed'])}"
                spread = [_pct(np.median(e)), _pct(e.max())]
            lines.append(
                f"| dynamic, NNWarp + {d['fix']} (all / 2nd half) | {d['frames']} | - | - |"
                f" {means} | {spread[0]} | {spread[1]} | - |"
            )
        names = {"nnwarp": "NNWarp", "linear": "linear", "fixed": f"NNWarp + {d.get('fix')}"}
        lines += [""] if div else []
        for method, info in div.items():
            who, whose = names.get(method, method), "its errors"
            if method == "full":
                who, whose = "full FEM, the reference,", "every method's errors"
            lines.append(
                f"- dynamic run: {who} failed at frame {info['frame']} ({info['reason']});"
                f" {whose} from then on are not finite (NaN, null in JSON)."
            )
    t = results.get("trajectory")
    if t:
        lines.append("")
        lines.append("| trajectory | dt | full FEM Hz | NNWarp Hz | tip error (rel. L2 of curve) |")
        lines.append("|---|---|---|---|---|")
        for run in t["runs"]:
            lines.append(
                f"| {t['node_description']} | 1/{round(1 / run['dt'])} s |"
                f" {run['freq_full']:.3f} | {run['freq_nnwarp']:.3f} | {_pct(run['curve_error'])} |"
            )
    return "\n".join(lines)


__all__ = [
    "DynamicResult",
    "StaticRow",
    "coverage_magnitude",
    "dynamic_errors",
    "heldout_fields",
    "load_beam",
    "markdown_table",
    "run_evaluation",
    "shape_fields",
    "static_errors",
    "static_poses",
]
