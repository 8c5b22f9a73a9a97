"""NNWarp against the warping baselines across load, damping model and tessellation.

    python benchmarks/compare_sweep.py [--meshes beam,tapered,twisted]
        [--young 5e3,2e3,1e3] [--damping rest,tangent] [--rayleigh 4,0.01] [--frames 100]
        [--static] [--timing-frames 60] [--resolution 24,4,4] [--json FILE]

Every combination is one `nnwarp compare` run (`nnwarp.evaluate.compare.run_comparison`:
gravity from rest, nu = 0.3, implicit Euler dt 0.01, Rayleigh `--rayleigh`, the shipped
Neo-Hookean net in float32) with linear, modal, rotation-strain, NNWarp and full FEM (the
reference). A softer material (smaller E) sags further: full FEM's max |u| is printed.
"beam" is the authors' `dummybar.1`; "box" is the same beam generated at
`--resolution`, as are the other shapes (tapered, twisted, ...).

`--damping` lists the stiffnesses in full FEM's Rayleigh damping to run, comma-separated
(default both): "rest" (K0, what the linear and warped methods use in their unrotated
linear state) and "tangent" (the step's tangent stiffness, which does not damp rigid
rotation; `FullSimulator(damping=...)`).

`--static` compares the equilibria under the load instead (`CompareConfig(static=True)`),
each method's frame time from `--timing-frames` dynamic frames from rest: cheap enough
for fine tessellations, where a full FEM run of many frames is not.

Each row prints the error of the best warping baseline and of NNWarp (dynamic: mean over
the frames / last frame), NNWarp's ratio to that baseline (issue 6 asks <= 1/3) and
NNWarp's frame time over linear's from the same run (asks <= 2; median of the frames),
after one short comparison that is discarded (the process's warm-up). Run on a quiet
machine.
"""

from __future__ import annotations

import interrupt_guard  # noqa: F401 - first: Ctrl-C in the imports below is one line

# isort: split
from common import (
    AUTHORS,
    Figures,
    add_json_option,
    count,
    listed,
    names,
    number,
    parser,
    run,
)
from nnwarp.evaluate.compare import CompareConfig, run_comparison
from nnwarp.mesh.generate import BEAM_KINDS
from nnwarp.mesh.load import load_mesh
from nnwarp.sim.setup import DAMPING_MODELS

METHODS = ["linear", "modal", "rotation-strain", "nnwarp", "full"]
MESHES = ["beam", *BEAM_KINDS]
"""--meshes: the authors' beam, or a generated shape (`nnwarp.mesh.generate.BEAM_KINDS`)."""


def mesh_spec(name: str) -> str:
    """The authors' beam file for "beam", the generated box beam for "box", else the
    generated shape's name."""
    if name == "beam":
        return str(AUTHORS / "dummybar.1")
    return "beam" if name == "box" else name


def sweep_row(
    name: str,
    young: float,
    damping: str,
    frames: int,
    resolution,
    static: bool = False,
    timing_frames: int = 60,
    rayleigh: tuple[float, float] = (4.0, 0.01),
) -> dict:
    mesh, anchors = load_mesh(mesh_spec(name), resolution=resolution)
    config = CompareConfig(
        young=young,
        damping=damping,
        frames=frames,
        static=static,
        timing_frames=timing_frames,
        rayleigh=rayleigh,
    )
    result = run_comparison(mesh, anchors, METHODS, config)
    rows, summary = result["methods"], result["summary"]
    best = summary["best_baseline"]
    linear_ms, nnwarp_ms = rows["linear"]["ms_per_frame"], rows["nnwarp"]["ms_per_frame"]
    return {
        "mesh": name,
        "nodes": mesh.n_nodes,
        "young": young,
        "damping": "static" if static else damping,
        "rayleigh": list(rayleigh),
        "frames": 0 if static else frames,
        "max_displacement": rows["full"]["max_displacement"],
        "best_baseline": best,
        "baseline_mean": rows[best]["mean_error"],
        "baseline_final": rows[best]["final_error"],
        "nnwarp_mean": rows["nnwarp"]["mean_error"],
        "nnwarp_final": rows["nnwarp"]["final_error"],
        "nnwarp_converged": rows["nnwarp"].get("converged", True),
        "linear_mean": rows["linear"]["mean_error"],
        "error_ratio": summary["error_ratio"],
        "time_ratio": nnwarp_ms / linear_ms,
        "nnwarp_ms": nnwarp_ms,
        "linear_ms": linear_ms,
    }


def _pair(mean: float, final: float) -> str:
    """ "mean / final%", or one figure where they are the same (static)."""
    if mean == final:
        return f"{100 * mean:.2f}%"
    return f"{100 * mean:.2f} / {100 * final:.2f}%"


def markdown(rows: list[dict]) -> str:
    head = (
        "| mesh (nodes) | E | run | max abs(u) | linear | best warp | NNWarp |"
        " NNWarp / best | NNWarp ms / linear ms |\n|---|---|---|---|---|---|---|---|---|"
    )
    lines = [head]
    for r in rows:
        lines.append(
            f"| {r['mesh']} ({r['nodes']}) | {r['young']:g} | {r['damping']} |"
            f" {r['max_displacement']:.2f} | {100 * r['linear_mean']:.2f}% |"
            f" {r['best_baseline']} {_pair(r['baseline_mean'], r['baseline_final'])} |"
            f" {_pair(r['nnwarp_mean'], r['nnwarp_final'])} |"
            f" {r['error_ratio']:.2f} | {r['nnwarp_ms']:.2f} / {r['linear_ms']:.2f}"
            f" ({r['time_ratio']:.1f}x) |"
        )
    return "\n".join(lines)


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument(
        "--meshes",
        type=names(MESHES, "mesh"),
        default="beam,tapered,twisted",
        help=f"comma-separated, from {', '.join(MESHES)}",
    )
    ap.add_argument(
        "--young",
        type=listed(number(0, strict=True)),
        default="5e3,2e3,1e3",
        help="comma-separated Young's moduli (Pa)",
    )
    ap.add_argument(
        "--damping",
        type=names(DAMPING_MODELS, "damping"),
        default="rest,tangent",
        help="full FEM's damping stiffness, comma-separated: rest, tangent (default both)",
    )
    ap.add_argument("--rayleigh", type=listed(number(0), 2), default="4,0.01", help="alpha,beta")
    ap.add_argument("--frames", type=count(1), default=100, help="frames of each dynamic run")
    ap.add_argument("--static", action="store_true", help="compare equilibria (see above)")
    ap.add_argument("--timing-frames", type=count(1), default=60, help="frames timed with --static")
    ap.add_argument(
        "--resolution",
        type=listed(count(1), 3),
        default="24,4,4",
        help="stem cells of generated shapes, nx,ny,nz",
    )
    add_json_option(ap)
    args = ap.parse_args()
    resolution = tuple(args.resolution)
    rayleigh = tuple(args.rayleigh)
    report = Figures("compare_sweep", args.json, resolution=resolution, rows=[])
    rows = report.rows
    # A short comparison first, discarded: a process's first runs load the compiled kernels
    # and fill the caches, so the first row's time ratio read high.
    sweep_row(args.meshes[0], args.young[0], "rest", 3, resolution, args.static, 3, rayleigh)
    for name in args.meshes:
        for young in args.young:
            for damping in ["rest"] if args.static else args.damping:
                row = sweep_row(
                    name,
                    young,
                    damping,
                    args.frames,
                    resolution,
                    args.static,
                    args.timing_frames,
                    rayleigh,
                )
                rows.append(row)
                print(
                    f"{name} E={young:g} {row['damping']}: ratio {row['error_ratio']:.2f},"
                    f" time {row['time_ratio']:.1f}x",
                    flush=True,
                )
    print()
    if not args.static:
        print(f"Rayleigh {rayleigh}, {args.frames} frames of dt 0.01\n")
    print(markdown(rows))
    report.write()


if __name__ == "__main__":
    run(main)
