"""Extrapolation study: NNWarp beyond its training coverage (Luo et al. 2020, Figs. 18-19).

The shipped nets were trained on the authors' beam under directional fields
e = [sin b cos a, cos b, sin b sin a], a, b in [0, pi/2], at magnitudes up to the
training ramp's top, ``1.5 m_cap`` (`nnwarp.evaluate.accuracy.coverage_magnitude`).
Two sweeps leave that range:

- magnitude sweep: one in-range direction at fractions 0 .. 2 of the top magnitude;
- direction sweep: a fixed in-range fraction of each direction's own top magnitude
  while one angle (b by default, or a) sweeps beyond [0, pi/2].

At every load the static ground truth (`nnwarp.sim.full.solve_static`, warm-started from
the previous load of the sweep; NaN once Newton fails) is compared with

- NNWarp's quasi-static pose under each coverage policy, "clamp", "warn" (the net
  evaluated unclamped) and "fallback" (modal warping at nodes outside coverage; see
  `nnwarp.sim.guard`). The fixed point a = K^-1 R(a)^T f does not depend on the policy
  (the warp does not feed back), so it is solved once per load (warm-started from the
  previous load) and warped under each policy;
- "modal": modal warping of that same linear pose a (`nnwarp.sim.baselines.modal_warp`);
- "linear": K^-1 f.

Errors are relative L2 (`nnwarp.evaluate.metrics.relative_l2`); each row also gives the
fraction of free nodes whose net inputs leave the coverage box. `summary` reports the
largest error each method reaches beyond coverage (the point of the fallback policy is
to bound it). `plot_study` draws the two error curves with the trained range shaded.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path

import numpy as np

from nnwarp.data.fields import FieldSpec, angles_to_direction
from nnwarp.errors import ConvergenceError, ParameterError
from nnwarp.evaluate.accuracy import coverage_magnitude, load_beam
from nnwarp.evaluate.metrics import max_relative_displacement, relative_l2
from nnwarp.evaluate.reference import ReferenceMaterial, build_exact
from nnwarp.fem.assembly import ElasticBody
from nnwarp.fem.materials import material_by_name
from nnwarp.files import atomic_write_with
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.nn.mlp import MLP
from nnwarp.nn.nets import load_shipped_net
from nnwarp.sim.baselines import modal_warp
from nnwarp.sim.full import solve_static
from nnwarp.sim.guard import CoverageGuard
from nnwarp.solvers.newton import NewtonOptions

POLICIES: tuple[str, ...] = ("clamp", "warn", "fallback")
METHODS: tuple[str, ...] = (*POLICIES, "modal", "linear")
LABELS = {
    "clamp": "NNWarp (clamp)",
    "warn": "NNWarp (warn, unclamped)",
    "fallback": "NNWarp (fallback)",
    "modal": "modal warping",
    "linear": "linear",
}
TRAINED_ANGLES = (0.0, 0.5 * math.pi)  # both a and b
TRAINED_FRACTION = 1.0  # magnitudes up to the ramp's top
CAP = 2.0  # the training ramp stops once the ground truth's max |u| / r passes this

FULL_FRACTIONS = (0.05, 0.2, 0.4, 0.6, 0.8, 1.0, 1.2, 1.4, 1.5, 1.6, 1.8, 2.0)
QUICK_FRACTIONS = (0.3, 1.0, 1.5, 2.0)
FULL_ANGLES = tuple(float(v) for v in np.linspace(0.0, math.pi, 10))
QUICK_ANGLES = (0.6, 1.2, 2.2, 3.0)


def _direction(sweep: str, angle: float, alpha: float, beta: float) -> tuple[float, float]:
    """(a, b) of a direction-sweep point."""
    if sweep == "beta":
        return alpha, angle
    if sweep == "alpha":
        return angle, beta
    raise ParameterError(f"sweep must be 'alpha' or 'beta', got {sweep!r}")


def _in_trained(angle: float) -> bool:
    lo, hi = TRAINED_ANGLES
    return lo - 1e-9 <= angle <= hi + 1e-9


class _Study:
    """Shared set-up of one mesh: the simulator, one guard per policy, the FE body."""

    def __init__(
        self,
        mesh: TetMesh,
        anchors: np.ndarray,
        net: MLP,
        material: ReferenceMaterial,
        poisson: float,
    ) -> None:
        self.sim = build_exact("nnwarp", material.setup(mesh, anchors, poisson), net)
        self.guards = {p: CoverageGuard(self.sim.coverage, p) for p in POLICIES}
        self.body = ElasticBody(
            mesh,
            material_by_name(material.name, material.young, poisson),
            anchors,
            material.density,
        )
        free = np.ones(mesh.n_nodes, dtype=bool)
        free[np.asarray(anchors)] = False
        self.n_free = int(free.sum())
        self.options = NewtonOptions(rtol=1e-7, max_iter=40)

    def unit_forces(self, alpha: float, beta: float) -> tuple[FieldSpec, np.ndarray]:
        spec = FieldSpec("directional", angles_to_direction(alpha, beta), (0.0, 0.0, 0.0), 0.3)
        self.sim.set_field(spec.field(1.0))
        return spec, spec.field(1.0).nodal_forces(self.sim.mesh.X, self.body.node_volume)

    def evaluate(
        self,
        f: np.ndarray,
        u_ref: np.ndarray | None,
        a0: np.ndarray | None,
        load_steps: int,
        truth: bool = True,
    ) -> tuple[dict, np.ndarray | None, np.ndarray]:
        """One load: (row, ground truth or None, linear pose a).

        ``u_ref`` warm-starts the ground truth (None: from rest); ``a0`` the fixed point;
        ``truth=False`` skips the ground truth (errors NaN).
        """
        t0 = time.perf_counter()
        newton = -1
        if not truth:
            u_ref = None
        else:
            try:
                u_ref, result = solve_static(
                    self.body, f, u0=u_ref, options=self.options, load_steps=load_steps
                )
                newton = int(result.iterations)
            except ConvergenceError:
                u_ref = None
        t1 = time.perf_counter()
        sim = self.sim
        _, a, info = sim.quasi_static(f, a0=a0)
        poses: dict[str, np.ndarray] = {}
        outside = 0
        saved = sim.guard
        try:
            with warnings.catch_warnings():
                # "warn" warns at the first pose outside coverage; here that is the point.
                warnings.simplefilter("ignore", UserWarning)
                for policy, guard in self.guards.items():
                    sim.guard = guard
                    poses[policy] = sim.warp(a)
                    outside = sim.extrapolated
        finally:
            sim.guard = saved
        u_modal = modal_warp(sim.frame.curl(a), a)
        u_modal[sim.anchors] = 0.0
        poses["modal"] = u_modal
        poses["linear"] = sim.linear.static_solve(f)
        row: dict = {
            "outside_fraction": outside / max(self.n_free, 1),
            "fixed_point_converged": bool(info["converged"]),
            "newton_iterations": newton,
            "max_disp": float("nan"),
            "seconds": time.perf_counter() - t0,
            "seconds_ground_truth": t1 - t0,
        }
        for m in METHODS:
            row[f"err_{m}"] = float("nan") if u_ref is None else relative_l2(poses[m], u_ref)
        if u_ref is not None:
            row["max_disp"] = max_relative_displacement(u_ref, sim.frame.radius)
        return row, u_ref, a


def magnitude_sweep(
    study: _Study,
    alpha: float = 0.4,
    beta: float = 1.2,
    fractions: Sequence[float] = FULL_FRACTIONS,
    load_steps: int = 2,
    progress: Callable[[str], None] | None = None,
    cap: float = CAP,
    on_row: Callable[[dict], None] | None = None,
) -> dict:
    """Errors along increasing magnitudes of one direction (module docstring);
    ``on_row`` is called with each load's row once it is done (what an interrupted run
    keeps; without the ``in_coverage`` the whole sweep decides).

    Returns
    -------
    {"alpha", "beta", "top_magnitude", "covered_fraction", "rows": [{"fraction",
    "magnitude", "in_coverage", "err_<method>", "outside_fraction", "max_disp", ...}]},
    rows in increasing fraction. ``covered_fraction``: the trained part of the sweep,
    min(1, `cap_fraction`).
    """
    _, unit = study.unit_forces(alpha, beta)
    top = coverage_magnitude(study.sim, unit)
    rows, u_ref, a_prev, failed = [], None, None, False
    for frac in sorted(float(v) for v in fractions):
        f = frac * top * unit
        # Once the ground truth fails, larger loads are not tried (errors NaN).
        row, u_ref, a_prev = study.evaluate(f, u_ref, a_prev, load_steps, truth=not failed)
        failed = u_ref is None
        row.update(fraction=frac, magnitude=frac * top)
        rows.append(row)
        if on_row:  # before the line: a row said done is kept
            on_row(row)
        if progress:
            progress(_progress_line(f"magnitude {100 * frac:.0f}%", row))
    covered = min(TRAINED_FRACTION, cap_fraction(rows, cap))
    for row in rows:
        row["in_coverage"] = row["fraction"] <= covered + 1e-12
    return {
        "alpha": alpha,
        "beta": beta,
        "top_magnitude": top,
        "covered_fraction": covered,
        "rows": rows,
    }


def cap_fraction(rows: list[dict], cap: float = CAP) -> float:
    """Fraction at which the ground truth's max |u| / r first passes ``cap``
    (interpolated; inf if it never does).

    The training ramp stops there (`nnwarp.data.poses`), so magnitudes beyond it are
    outside the training coverage even below the ramp's top.
    """
    prev_f, prev_d = 0.0, 0.0
    for r in rows:
        d = r["max_disp"]
        if not np.isfinite(d):
            return prev_f
        if d > cap:
            return prev_f + (r["fraction"] - prev_f) * (cap - prev_d) / max(d - prev_d, 1e-300)
        prev_f, prev_d = r["fraction"], d
    return math.inf


def direction_sweep(
    study: _Study,
    sweep: str = "beta",
    angles: Sequence[float] = FULL_ANGLES,
    alpha: float = 0.4,
    beta: float = 1.2,
    fraction: float = 0.6,
    load_steps: int = 4,
    progress: Callable[[str], None] | None = None,
    on_row: Callable[[dict], None] | None = None,
) -> dict:
    """Errors at ``fraction`` of each direction's own top magnitude, sweeping one angle
    (``on_row``: called with each direction's row once it is done).

    The ground truth of each direction is warm-started from the previous direction's (the
    magnitudes differ, so ``load_steps`` increments go from that pose to the new load);
    when it fails it is retried once from rest.

    Returns
    -------
    {"sweep", "alpha", "beta", "fraction", "rows": [{"angle", "alpha", "beta",
    "magnitude", "in_coverage", "err_<method>", "outside_fraction", ...}]};
    ``in_coverage``: the angle is in the trained range and the ground truth stays
    within the training ramp's cap (max |u| / r <= 2).
    """
    rows, u_ref, a_prev = [], None, None
    for angle in sorted(float(v) for v in angles):
        a_ang, b_ang = _direction(sweep, angle, alpha, beta)
        _, unit = study.unit_forces(a_ang, b_ang)
        top = coverage_magnitude(study.sim, unit)
        f = fraction * top * unit
        row, u_new, a_prev = study.evaluate(f, u_ref, a_prev, load_steps)
        if u_new is None and u_ref is not None:
            row, u_new, a_prev = study.evaluate(f, None, None, 2 * load_steps)
        u_ref = u_new
        row.update(
            angle=angle,
            alpha=a_ang,
            beta=b_ang,
            magnitude=fraction * top,
            in_coverage=_in_trained(angle) and not row["max_disp"] > CAP,
        )
        rows.append(row)
        if on_row:  # before the line: a row said done is kept
            on_row(row)
        if progress:
            progress(_progress_line(f"{sweep} {angle:.2f}", row))
    return {"sweep": sweep, "alpha": alpha, "beta": beta, "fraction": fraction, "rows": rows}


def _progress_line(what: str, row: dict) -> str:
    errs = " ".join(f"{m} {row[f'err_{m}']:.3g}" for m in METHODS)
    return f"  {what}: {errs}; outside {100 * row['outside_fraction']:.0f}%"


def _max_beyond(rows: list[dict], method: str) -> float:
    vals = [r[f"err_{method}"] for r in rows if not r["in_coverage"]]
    vals = [v for v in vals if np.isfinite(v)]
    return float(max(vals)) if vals else float("nan")


def summary(result: dict) -> dict:
    """Largest error of each method beyond coverage, per sweep and overall.

    Returns
    -------
    {"magnitude": {method: max err}, "direction": {...}, "overall": {...}}.
    """
    out: dict[str, dict[str, float]] = {}
    for key in ("magnitude", "direction"):
        out[key] = {m: _max_beyond(result[key]["rows"], m) for m in METHODS}
    rows = result["magnitude"]["rows"] + result["direction"]["rows"]
    out["overall"] = {m: _max_beyond(rows, m) for m in METHODS}
    return out


def run_study(
    mesh: TetMesh | None = None,
    anchors: np.ndarray | None = None,
    net: MLP | None = None,
    quick: bool = False,
    out: str | Path | None = None,
    material: ReferenceMaterial | None = None,
    poisson: float = 0.3,
    alpha: float = 0.4,
    beta: float = 1.2,
    sweep: str = "beta",
    direction_fraction: float = 0.6,
    fractions: Sequence[float] | None = None,
    angles: Sequence[float] | None = None,
    progress: bool | Callable[[str], None] = False,
    on_row: Callable[[str, dict], None] | None = None,
) -> dict:
    """Both sweeps (and, with ``out``, the plots) on a mesh; default the authors' beam
    with the shipped Neo-Hookean net.

    Parameters
    ----------
    mesh, anchors : the body (default `load_beam()`: the authors' beam).
    net : the net (default the shipped "neo-hookean" net).
    quick : fewer magnitudes and angles (`QUICK_FRACTIONS`, `QUICK_ANGLES`).
    out : folder for the plots (none written when None).
    material, poisson : ground truth material (default Neo-Hookean, E 1e4, density 1).
    alpha, beta : the in-range direction of the magnitude sweep, and the fixed angle of
        the direction sweep.
    sweep : the angle the direction sweep varies, "beta" or "alpha".
    direction_fraction : magnitude of the direction sweep, as a fraction of the top.
    fractions, angles : override the magnitude fractions / swept angles.
    progress : print one line per load (True), or call this with it.
    on_row : called with the sweep's name ("magnitude" or "direction") and each load's
        row once it is done (what an interrupted run keeps, benchmarks/extrapolation.py).

    Returns
    -------
    plain dict: {"mesh", "n_nodes", "material", "magnitude": ..., "direction": ...,
    "summary": ..., "plots": [paths], "seconds"}.
    """
    t0 = time.perf_counter()
    description = getattr(mesh, "name", "")
    if mesh is None:
        mesh, anchors, description = load_beam()
    if anchors is None:
        raise ParameterError("anchors are needed with a mesh")
    if net is None:
        net = load_shipped_net("neo-hookean")
    material = material or ReferenceMaterial()
    say = progress if callable(progress) else (print if progress else None)
    study = _Study(mesh, np.asarray(anchors), net, material, poisson)
    if fractions is None:
        fractions = QUICK_FRACTIONS if quick else FULL_FRACTIONS
    if angles is None:
        angles = QUICK_ANGLES if quick else FULL_ANGLES
    if say:
        say(f"magnitude sweep (a={alpha}, b={beta}) on {description}")
    mag = magnitude_sweep(
        study, alpha, beta, fractions, progress=say, on_row=on_row and partial(on_row, "magnitude")
    )
    if say:
        say(f"direction sweep ({sweep}) at {100 * direction_fraction:.0f}% of the top")
    dirs = direction_sweep(
        study, sweep, angles, alpha, beta, direction_fraction, progress=say,
        on_row=on_row and partial(on_row, "direction"),
    )  # fmt: skip
    result: dict = {
        "mesh": description,
        "n_nodes": int(mesh.n_nodes),
        "material": {
            "name": material.name,
            "young": material.young,
            "poisson": poisson,
            "density": material.density,
        },
        "magnitude": mag,
        "direction": dirs,
    }
    result["summary"] = summary(result)
    result["plots"] = [str(p) for p in plot_study(result, out)] if out is not None else []
    result["seconds"] = time.perf_counter() - t0
    return result


def _pct(x: float) -> str:
    return "n/a" if not np.isfinite(x) else f"{100 * x:.1f}%"


def _sweep_rows(rows: list[dict], lead_head: str, lead: Callable[[dict], str]) -> list[str]:
    """A sweep's table: its head and a line a row, the row's leading cells by ``lead``
    under ``lead_head`` (cells joined by " | "), then max |u|/r, the methods' errors and
    the share of nodes outside the coverage."""
    head = " | ".join(LABELS[m] for m in METHODS)
    columns = lead_head.count("|") + 1 + len(METHODS) + 2
    lines = [
        f"| {lead_head} | max\\|u\\|/r | {head} | nodes outside |",
        "|" + "|".join(["---"] * columns) + "|",
    ]
    for r in rows:
        errs = " | ".join(_pct(r[f"err_{m}"]) for m in METHODS)
        lines.append(
            f"| {lead(r)} | {r['max_disp']:.2f} | {errs} | {100 * r['outside_fraction']:.1f}% |"
        )
    return lines


def _magnitude_rows(rows: list[dict]) -> list[str]:
    """The magnitude sweep's table (`_sweep_rows`)."""
    return _sweep_rows(rows, "% of ramp top", lambda r: f"{100 * r['fraction']:.0f}%")


def _direction_rows(rows: list[dict], name: str) -> list[str]:
    """The direction sweep's table (``name`` the swept angle; `_sweep_rows`)."""
    return _sweep_rows(
        rows,
        f"{name} (rad) | in coverage",
        lambda r: f"{r['angle']:.2f} | {'yes' if r['in_coverage'] else 'no'}",
    )


def partial_table(done: dict) -> str:
    """The rows of both sweeps finished so far (``done``: {"magnitude": {"rows"},
    "direction": {"rows"}}), for a study stopped midway (it printed none)."""
    lines = []
    if done["magnitude"]["rows"]:
        lines += [
            "### Magnitude sweep (the rows finished)",
            "",
            *_magnitude_rows(done["magnitude"]["rows"]),
        ]
    if done["direction"]["rows"]:
        lines += ["", "### Direction sweep (the rows finished)", ""]
        lines += _direction_rows(done["direction"]["rows"], "angle")
    return "\n".join(lines)


def markdown_table(result: dict) -> str:
    """Markdown tables of both sweeps and the beyond-coverage maxima."""
    head = " | ".join(LABELS[m] for m in METHODS)
    mag = result["magnitude"]
    lines = [
        f"### Magnitude sweep (a = {mag['alpha']:.2f}, b = {mag['beta']:.2f};"
        f" 100% = training ramp top {mag['top_magnitude']:.4g}; trained up to"
        f" {100 * mag['covered_fraction']:.0f}%, where the ground truth passes"
        f" max|u|/r = {CAP:g} or the top)",
        "",
        *_magnitude_rows(mag["rows"]),
    ]
    d = result["direction"]
    fixed = f"a = {d['alpha']:.2f}" if d["sweep"] == "beta" else f"b = {d['beta']:.2f}"
    name = "b" if d["sweep"] == "beta" else "a"
    lines += [
        "",
        f"### Direction sweep ({name} swept, {fixed}; {100 * d['fraction']:.0f}% of each"
        " direction's training top; trained angles [0, pi/2]; a row is in coverage where"
        " both its angle and its pose are, which the pose can leave at a trained angle)",
        "",
        *_direction_rows(d["rows"], name),
    ]
    s = result["summary"]
    lines += [
        "",
        "### Largest error beyond the training coverage",
        "",
        f"| sweep | {head} |",
        "|" + "|".join(["---"] * (len(METHODS) + 1)) + "|",
    ]
    for key in ("magnitude", "direction", "overall"):
        lines.append(f"| {key} | " + " | ".join(_pct(s[key][m]) for m in METHODS) + " |")
    return "\n".join(lines)


STYLES = {
    "clamp": ("tab:blue", "-", "o"),
    "warn": ("tab:red", "-", "x"),
    "fallback": ("tab:green", "-", "s"),
    "modal": ("tab:purple", "--", "^"),
    "linear": ("tab:gray", ":", "."),
}


def _save(fig: object, path: Path) -> Path:

    atomic_write_with(path, lambda tmp: fig.savefig(tmp, dpi=120, format="png"))  # type: ignore[attr-defined]
    return path


def plot_study(result: dict, out: str | Path) -> list[Path]:
    """error_vs_magnitude.png and error_vs_direction.png in ``out`` (atomic writes).

    Each shows one curve per method, the trained range shaded, and a dashed line at the
    largest error fallback (green) and warn (red) reach beyond coverage.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    paths = []
    panels = (
        (
            "magnitude",
            "fraction",
            100.0,
            "load magnitude (% of the training ramp's top)",
            (0.0, 100.0 * TRAINED_FRACTION),
            "error_vs_magnitude.png",
        ),
        ("direction", "angle", 1.0, "", TRAINED_ANGLES, "error_vs_direction.png"),
    )
    for key, xkey, scale, xlabel, shade, name in panels:
        sweep = result[key]
        rows = sweep["rows"]
        if key == "magnitude":
            shade = (0.0, min(sweep["covered_fraction"], TRAINED_FRACTION))
        if key == "direction":
            xlabel = (
                f"{'b' if sweep['sweep'] == 'beta' else 'a'} (rad); force at"
                f" {100 * sweep['fraction']:.0f}% of its training top"
            )
        fig, ax = plt.subplots(figsize=(7.0, 4.5))
        ax.axvspan(scale * shade[0], scale * shade[1], color="0.9", label="trained range")
        x = [scale * r[xkey] for r in rows]
        for m in METHODS:
            color, ls, mk = STYLES[m]
            ax.plot(
                x,
                [100 * r[f"err_{m}"] for r in rows],
                ls=ls,
                marker=mk,
                color=color,
                label=LABELS[m],
            )
        best = result["summary"][key]
        for m in ("fallback", "warn"):
            if np.isfinite(best[m]):
                ax.axhline(
                    100 * best[m],
                    color=STYLES[m][0],
                    ls="--",
                    lw=0.8,
                    label=f"max {m} beyond coverage: {100 * best[m]:.1f}%",
                )
        ax2 = ax.twinx()
        ax2.plot(x, [100 * r["outside_fraction"] for r in rows], color="k", lw=0.8, alpha=0.5)
        ax2.set_ylabel("nodes outside coverage (%, thin black)")
        ax2.set_ylim(0, 105)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("relative L2 error vs full FEM (%)")
        ax.set_title(f"NNWarp extrapolation: {key} sweep ({result.get('mesh', '')})", fontsize=9)
        ax.legend(fontsize=7, loc="upper left")
        ax.grid(alpha=0.3)
        fig.tight_layout()
        paths.append(_save(fig, out / name))
        plt.close(fig)
    return paths


def to_json(result: dict) -> dict:
    """The result with NaN replaced by None (strict JSON)."""

    def clean(v: object) -> object:
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [clean(x) for x in v]
        return v

    return clean(result)  # type: ignore[return-value]
