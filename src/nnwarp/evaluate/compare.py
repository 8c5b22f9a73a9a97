"""Side-by-side comparison of NNWarp with its baselines on one mesh (Luo et al. 2020,
Sec. 6, "Comparison with existing geometry warping methods", Fig. 13).

Every method runs the same mesh, anchors, external force, integrator, time step,
Rayleigh damping and number of frames:

- ``linear``: plain linear elasticity (`nnwarp.sim.linear.LinearSimulator`);
- ``modal``: modal warping (Choi and Ko 2005, `nnwarp.sim.warping`);
- ``rotation-strain``: rotation-strain warping with Poisson reconstruction (Huang et
  al. 2011, `nnwarp.sim.warping`);
- ``corotational``: co-rotational linear FEM, per-element stiffness warping refactorized
  every step (Mueller et al. 2002, `nnwarp.sim.corotational`);
- ``rotated``: the force-rotated linear step of NNWarp's Eq. 6 without the net (NNWarp
  with a zero correction): what the net's warp is added to;
- ``nnwarp``: the NNWarp simulator with a trained net (`nnwarp.sim.nnwarp`); with
  ``CompareConfig(refine=K)`` each step (or the static pose) is refined by K
  quasi-Newton iterations toward the material's solution (`nnwarp.sim.refine`);
- ``full``: full nonlinear FEM of the chosen material, the ground truth
  (`nnwarp.sim.full.FullSimulator`), always run.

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
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from nnwarp.errors import ParameterError
from nnwarp.evaluate.metrics import relative_l2
from nnwarp.fem.materials import material_by_name
from nnwarp.mesh.generate import BEAM_KINDS
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.sim.forces import DirectionalField, ForceField, Gravity
from nnwarp.sim.integrators import integrator_by_name
from nnwarp.files import atomic_write_with
from nnwarp.sim.residual import PhysicsCheck, Residual, physics_check

METHODS: tuple[str, ...] = (
    "linear",
    "modal",
    "rotation-strain",
    "corotational",
    "rotated",
    "nnwarp",
    "full",
)
"""Every method name `run_comparison` accepts, in table order."""

WARPING_BASELINES: tuple[str, ...] = ("modal", "rotation-strain")
"""The geometric warping methods NNWarp's error is weighed against (the paper's Sec. 6
baselines). Co-rotational FEM is a simulation, not a warp of the linear solution: its
ratio is reported apart ("corotational_error_ratio")."""

NET_DTYPES = {"float32": np.float32, "float64": np.float64}
"""`CompareConfig.net_dtype` names."""

LABELS = {
    "linear": "linear",
    "modal": "modal warping",
    "rotation-strain": "rotation-strain warping",
    "corotational": "co-rotational linear",
    "rotated": "force-rotated linear",
    "nnwarp": "NNWarp",
    "full": "full FEM",
}


@dataclass(frozen=True)
class CompareConfig:
    """The shared set-up of every method in a comparison.

    Parameters
    ----------
    material : nonlinear material of the ground truth (and of NNWarp's net).
    young, poisson, density : Young's modulus (Pa), Poisson's ratio, kg / m^3.
    rayleigh : (alpha, beta) Rayleigh damping, C = alpha M + beta K.
    damping : the K of the damping of full FEM and co-rotational FEM, "rest" (K0, as in
        every other method) or "tangent" (the step's tangent, resp. warped, stiffness,
        which does not damp rigid rotation; see `nnwarp.sim.full.FullSimulator`). The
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
    """

    material: str = "neo-hookean"
    young: float = 5e3
    poisson: float = 0.3
    density: float = 1.0
    rayleigh: tuple[float, float] = (4.0, 0.01)
    damping: str = "rest"
    integrator: str = "implicit-euler"
    dt: float = 0.01
    frames: int = 100
    gravity: tuple[float, float, float] = (0.0, -9.81, 0.0)
    direction: tuple[float, float, float] | None = None
    magnitude: float = 1.0
    static: bool = False
    timing_frames: int = 20
    net_dtype: str = "float32"
    refine: int = 0

    def field(self) -> ForceField:
        """The external force field of the comparison."""
        if self.direction is not None:
            return DirectionalField(tuple(float(c) for c in self.direction), self.magnitude)
        return Gravity(tuple(float(c) for c in self.gravity), self.density)


def parse_methods(text: str | Sequence[str]) -> list[str]:
    """Method names from ``"linear,modal,..."`` (or a list), validated, in given order."""
    names = [m.strip().lower() for m in (text.split(",") if isinstance(text, str) else text)]
    names = [m for m in names if m]
    aliases = {"mw": "modal", "rsw": "rotation-strain", "corot": "corotational"}
    names = [aliases.get(m, m) for m in names]
    bad = [m for m in names if m not in METHODS]
    if bad or not names:
        raise ParameterError(f"unknown method(s) {bad or text!r}; choose from {', '.join(METHODS)}")
    return list(dict.fromkeys(names))


def load_mesh(
    spec: str,
    anchors: str | None = None,
    resolution: tuple[int, int, int] = (24, 4, 4),
) -> tuple[TetMesh, np.ndarray]:
    """A mesh and its anchors from a command-line spec.

    Parameters
    ----------
    spec : a tet mesh path (e.g. the authors' ``.../dummybar.1``), ``"beam"`` (the box
        training beam), or a `nnwarp.mesh.generate.BEAM_KINDS` name; beams are built
        like the training beam, [-3,3] x [-0.5,0.5]^2, anchored at the x = +3 end
        (`nnwarp.evaluate.accuracy.beam_like`).
    anchors : an anchor DOF file (authors' format) or a predicate like ``"x > 2.9"``;
        default the ``<mesh>.constraint.txt`` beside a mesh file, or the +x end of a beam.
    resolution : (3,) stem cells of a generated beam.

    Returns
    -------
    mesh, anchors (k,).
    """
    from nnwarp.evaluate.accuracy import beam_like
    from nnwarp.mesh.anchors import anchors_from_file, anchors_where
    from nnwarp.mesh.io import read_mesh

    kind = "box" if spec == "beam" else spec
    if kind in BEAM_KINDS:
        mesh, nodes = beam_like(kind, tuple(int(r) for r in resolution))
        mesh = TetMesh(mesh.X, mesh.tets, name=spec)
    else:
        mesh = read_mesh(spec)
        nodes = None
        if anchors is None:
            guess = Path(str(spec) + ".constraint.txt")
            if not guess.is_file():
                raise ParameterError(f"{spec}: no anchors given and no {guess.name} beside it")
            anchors = str(guess)
    if anchors is not None:
        if Path(anchors).is_file():
            nodes = anchors_from_file(anchors, mesh)
        else:
            nodes = anchors_where(mesh, anchors)
    return mesh, nodes


def build_simulator(
    method: str,
    mesh: TetMesh,
    anchors: np.ndarray,
    config: CompareConfig,
    net: object | None = None,
) -> object:
    """One method's simulator, all with the `init_state` / `step(state, forces)` interface.

    Parameters
    ----------
    method : a `METHODS` name.
    mesh, anchors : rest mesh and (k,) anchored nodes.
    config : shared set-up.
    net : NNWarp's network (default the shipped net of ``config.material``).
    """
    integrator = integrator_by_name(config.integrator, config.dt)
    common = dict(
        young=config.young,
        poisson=config.poisson,
        density=config.density,
        integrator=integrator,
        rayleigh=config.rayleigh,
    )
    if method == "linear":
        from nnwarp.sim.linear import LinearSimulator

        return LinearSimulator(mesh, anchors, **common)
    if method == "modal":
        from nnwarp.sim.warping import ModalWarpingSimulator

        return ModalWarpingSimulator(mesh, anchors, **common)
    if method == "rotation-strain":
        from nnwarp.sim.warping import RotationStrainWarpingSimulator

        return RotationStrainWarpingSimulator(mesh, anchors, **common)
    if method == "corotational":
        from nnwarp.sim.corotational import CorotationalLinearSimulator

        return CorotationalLinearSimulator(mesh, anchors, **common, damping=config.damping)
    if method in ("nnwarp", "rotated"):
        from nnwarp.nn.nets import load_shipped_net
        from nnwarp.sim.nnwarp import NNWarpSimulator

        net = net if net is not None else load_shipped_net(config.material)
        if method == "rotated":
            net = net.zeroed()
        if config.net_dtype not in NET_DTYPES:
            raise ParameterError(
                f"net_dtype must be one of {', '.join(NET_DTYPES)}, got {config.net_dtype!r}"
            )
        dtype = NET_DTYPES[config.net_dtype]
        material = material_by_name(config.material, config.young, config.poisson)
        refine = config.refine if method == "nnwarp" else 0
        return NNWarpSimulator(
            mesh,
            anchors,
            net,
            field=config.field(),
            net_dtype=dtype,
            refine=refine,
            material=material,
            **common,
        )
    if method == "full":
        from nnwarp.sim.full import FullSimulator

        material = material_by_name(config.material, config.young, config.poisson)
        return FullSimulator(
            mesh,
            anchors,
            material,
            config.density,
            integrator,
            config.rayleigh,
            damping=config.damping,
        )
    raise ParameterError(f"unknown method {method!r}; choose from {', '.join(METHODS)}")


def nodal_forces(mesh: TetMesh, field: ForceField) -> np.ndarray:
    """(n,3) nodal forces of a field through the lumped nodal volumes."""
    return field.nodal_forces(mesh.X, mesh.node_volumes)


def simulate(
    sim: object, forces: np.ndarray, frames: int, check: PhysicsCheck | None = None
) -> tuple[np.ndarray, np.ndarray, list[Residual]]:
    """Run `frames` steps from rest under constant forces.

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
    state = sim.init_state()
    us = np.empty((frames, *forces.shape))
    seconds = np.empty(frames)
    residuals = []
    for k in range(frames):
        t0 = time.perf_counter()
        new = sim.step(state, forces)
        seconds[k] = time.perf_counter() - t0
        if check is not None:
            residuals.append(check.step(state, new.u, forces))
        state = new
        us[k] = state.u
    return us, seconds, residuals


def static_pose(method: str, sim: object, forces: np.ndarray) -> tuple[np.ndarray, bool]:
    """One method's equilibrium under constant forces (see the module docstring).

    Parameters
    ----------
    method : a `METHODS` name.
    sim : its simulator from `build_simulator`.
    forces : (n,3) nodal forces.

    Returns
    -------
    u : (n,3) displacement; converged : False where NNWarp's fixed point did not converge.
    """
    if method == "full":
        from nnwarp.sim.full import solve_static

        return solve_static(sim.body, forces)[0], True
    if method in ("linear", "corotational"):
        return sim.static_solve(forces), True
    if method in WARPING_BASELINES:
        return sim.warp(sim.linear.static_solve(forces)), True
    if method in ("nnwarp", "rotated"):
        u, _, info = sim.quasi_static(forces)
        return u, bool(info["converged"])
    raise ParameterError(f"unknown method {method!r}; choose from {', '.join(METHODS)}")


def _static_row(
    method: str,
    sim: object,
    forces: np.ndarray,
    reference,
    timing_frames: int,
    check: PhysicsCheck,
) -> tuple[dict, object]:
    """One method's static row (error of its equilibrium, solve seconds, its physics
    check) and its ms a frame over `timing_frames` dynamic frames from rest."""
    t0 = time.perf_counter()
    u, converged = static_pose(method, sim, forces)
    seconds = time.perf_counter() - t0
    error = 0.0 if reference is None else relative_l2(u, reference)
    residual = check.static(u, forces)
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
    refined = getattr(sim, "last_refine", None)
    if refined is not None:
        row["refine"] = {"start": refined.start, "residuals": refined.residuals}
    return row, u


def run_comparison(
    mesh: TetMesh,
    anchors: np.ndarray,
    methods: Sequence[str] = METHODS,
    config: CompareConfig | None = None,
    net: object | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict:
    """Run every method under one set-up and measure it against full FEM.

    Parameters
    ----------
    mesh, anchors : rest mesh and (k,) anchored nodes.
    methods : `METHODS` names; "full" (the reference) is always run.
    config : shared set-up, default `CompareConfig()`.
    net : NNWarp's network (default the shipped net of the material).
    progress : called with a line after each method.

    Returns
    -------
    dict with "mesh" (name, nodes, tets), "config", "methods" (name -> "mean_error",
    "final_error", "max_error", "errors" (frames,), "ms_per_frame", "setup_s",
    "max_displacement") and "final" (name -> (n,3) last displacement, a
    numpy array; dropped by `to_json`).
    """
    config = config or CompareConfig()
    if config.frames < 1:
        raise ParameterError(f"frames must be >= 1, got {config.frames}")
    if config.static and config.timing_frames < 1:
        raise ParameterError(f"timing_frames must be >= 1, got {config.timing_frames}")
    methods = parse_methods(list(methods))
    order = ["full"] + [m for m in methods if m != "full"]
    forces = nodal_forces(mesh, config.field())
    reference = None
    check = None
    rows: dict[str, dict] = {}
    final: dict[str, np.ndarray] = {}
    for method in order:
        t0 = time.perf_counter()
        sim = build_simulator(method, mesh, anchors, config, net)
        setup = time.perf_counter() - t0
        if check is None:  # full FEM's set-up: the material's physics
            check = physics_check(sim, sim.body.material)
        if config.static:
            rows[method], final[method] = _static_row(
                method, sim, forces, reference, config.timing_frames, check
            )
            rows[method]["setup_s"] = setup
            reference = final[method] if reference is None else reference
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
            "setup_s": setup,
            "max_displacement": float(np.linalg.norm(us[-1], axis=1).max()),
            "residual": float(steps.mean()),
            "residual_max": float(steps.max()),
            "inverted": int(max(r.inverted for r in residuals)),
            "min_j": float(min(r.min_j for r in residuals)),
        }
        final[method] = us[-1]
        if progress is not None:
            r = rows[method]
            progress(
                f"{method}: mean error {100 * r['mean_error']:.2f}%, final"
                f" {100 * r['final_error']:.2f}%, {r['ms_per_frame']:.2f} ms/frame"
            )
    ordered = {m: rows[m] for m in METHODS if m in rows}
    return {
        "mesh": {"name": mesh.name, "nodes": mesh.n_nodes, "tets": mesh.n_tets},
        "anchors": int(len(anchors)),
        "config": asdict(config),
        "methods": ordered,
        "summary": summary(ordered),
        "final": {m: final[m] for m in ordered},
    }


def summary(rows: dict[str, dict]) -> dict[str, float | str | None]:
    """NNWarp's error against the best warping baseline and its frame time against linear.

    Returns
    -------
    dict with "best_baseline" (name or None), "error_ratio" (NNWarp mean error / best
    baseline's), "corotational_error_ratio" (NNWarp mean error / co-rotational FEM's),
    "time_ratio" (NNWarp ms per frame / linear's); None where a method is missing.
    """
    base = {m: rows[m]["mean_error"] for m in WARPING_BASELINES if m in rows}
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


def _label(method: str, config: dict) -> str:
    """A method's table label; NNWarp's says when it is refined."""
    if method == "nnwarp" and config.get("refine"):
        return f"NNWarp refined ({config['refine']} it.)"
    return LABELS[method]


def markdown_table(result: dict) -> str:
    """The comparison as a Markdown table plus the summary line."""
    mesh = result["mesh"]
    cfg = result["config"]
    head = (
        f"**{mesh['name']}** ({mesh['nodes']} nodes, {mesh['tets']} tets), {cfg['material']},"
        f" E = {cfg['young']:g}, nu = {cfg['poisson']:g}, "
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
                f"| {_label(m, cfg)} | {100 * r['mean_error']:.2f}%{note} | {r['residual']:.3g} |"
                f" {r['inverted']} | {r['max_displacement']:.3f} | {r['solve_s']:.3f} |"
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
                f"| {_label(m, cfg)} | {100 * r['mean_error']:.2f}% |"
                f" {100 * r['final_error']:.2f}% | {100 * r['max_error']:.2f}% |"
                f" {r['residual']:.3g} | {r['inverted']} | {r['ms_per_frame']:.2f} |"
                f" {r['setup_s']:.3f} |"
            )
    s = result["summary"]
    parts = []
    if s["error_ratio"] is not None:
        parts.append(
            f"NNWarp error / best warping baseline ({LABELS[s['best_baseline']]}):"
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
    ax.set_xticks(x, [LABELS[m] for m in names], rotation=20, ha="right")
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

    panels = {LABELS[m]: u for m, u in result["final"].items()}
    what = "equilibrium" if result["config"].get("static") else "last frame"
    return render_comparison(mesh, panels, path, title=f"{mesh.name}: {what}")


def write_outputs(mesh: TetMesh, result: dict, out: str | Path) -> list[Path]:
    """Write ``compare.md``, ``errors.png`` and ``frames.png`` under a folder."""
    from nnwarp.files import atomic_write_bytes

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    table = out / "compare.md"
    atomic_write_bytes(table, (markdown_table(result) + "\n").encode())
    return [
        table,
        plot_errors(result, out / "errors.png"),
        render_final(mesh, result, out / "frames.png"),
    ]
