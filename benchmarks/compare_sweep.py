"""NNWarp against the warping baselines across load, damping model and tessellation.

    python benchmarks/compare_sweep.py [--meshes beam,tapered,twisted] [--young 5e3,2e3,1e3]
        [--damping rest,tangent] [--frames 100] [--resolution 24,4,4] [--json FILE]

Every combination is one `nnwarp compare` run (`nnwarp.evaluate.compare.run_comparison`:
gravity from rest, nu = 0.3, implicit Euler dt 0.01, Rayleigh (4, 0.01), the shipped
Neo-Hookean net) with linear, modal, rotation-strain, NNWarp and full FEM (the
reference). A softer material (smaller E) sags further: max |u| is printed. "beam" is
the authors' `dummybar.1`; the other meshes are generated at `--resolution` stem cells.

`--damping` picks the stiffness in full FEM's Rayleigh damping: "rest" (K0, what the
linear and warped methods use in their unrotated linear state) or "tangent" (the step's
tangent stiffness, which does not damp rigid rotation; `FullSimulator(damping=...)`).

Each row prints the mean error over the frames and the last frame's error of the best
warping baseline and of NNWarp, NNWarp's ratio to that baseline from the means (issue 6
asks <= 1/3) and NNWarp's frame time over linear's from the same run (asks <= 2).
Timings are medians of the run's frames; run on a quiet machine.
"""

from __future__ import annotations

import argparse

from common import AUTHORS, machine, write_json
from nnwarp.evaluate.compare import CompareConfig, load_mesh, run_comparison

METHODS = ["linear", "modal", "rotation-strain", "nnwarp", "full"]


def mesh_spec(name: str) -> str:
    """The authors' beam file for "beam", else the generated shape's name."""
    return str(AUTHORS / "dummybar.1") if name == "beam" else name


def sweep_row(name: str, young: float, damping: str, frames: int, resolution) -> dict:
    mesh, anchors = load_mesh(mesh_spec(name), resolution=resolution)
    config = CompareConfig(young=young, damping=damping, frames=frames)
    result = run_comparison(mesh, anchors, METHODS, config)
    rows, summary = result["methods"], result["summary"]
    best = summary["best_baseline"]
    return {
        "mesh": name,
        "nodes": mesh.n_nodes,
        "young": young,
        "damping": damping,
        "frames": frames,
        "max_displacement": rows["full"]["max_displacement"],
        "best_baseline": best,
        "baseline_mean": rows[best]["mean_error"],
        "baseline_final": rows[best]["final_error"],
        "nnwarp_mean": rows["nnwarp"]["mean_error"],
        "nnwarp_final": rows["nnwarp"]["final_error"],
        "linear_mean": rows["linear"]["mean_error"],
        "error_ratio": summary["error_ratio"],
        "time_ratio": summary["time_ratio"],
        "nnwarp_ms": rows["nnwarp"]["ms_per_frame"],
        "linear_ms": rows["linear"]["ms_per_frame"],
    }


def markdown(rows: list[dict]) -> str:
    head = (
        "| mesh (nodes) | E | damping | max abs(u) | linear | best warp | NNWarp |"
        " NNWarp / best | NNWarp ms / linear ms |\n|---|---|---|---|---|---|---|---|---|"
    )
    lines = [head]
    for r in rows:
        lines.append(
            f"| {r['mesh']} ({r['nodes']}) | {r['young']:g} | {r['damping']} |"
            f" {r['max_displacement']:.2f} | {100 * r['linear_mean']:.2f}% |"
            f" {r['best_baseline']} {100 * r['baseline_mean']:.2f} /"
            f" {100 * r['baseline_final']:.2f}% |"
            f" {100 * r['nnwarp_mean']:.2f} / {100 * r['nnwarp_final']:.2f}% |"
            f" {r['error_ratio']:.2f} | {r['nnwarp_ms']:.2f} / {r['linear_ms']:.2f}"
            f" ({r['time_ratio']:.1f}x) |"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--meshes", default="beam,tapered,twisted")
    ap.add_argument("--young", default="5e3,2e3,1e3", help="comma-separated Young's moduli")
    ap.add_argument("--damping", default="rest,tangent", help="rest, tangent or both")
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--resolution", default="24,4,4", help="stem cells of generated shapes")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    resolution = tuple(int(v) for v in args.resolution.split(","))
    rows = []
    for name in args.meshes.split(","):
        for young in (float(e) for e in args.young.split(",")):
            for damping in args.damping.split(","):
                row = sweep_row(name, young, damping, args.frames, resolution)
                rows.append(row)
                print(
                    f"{name} E={young:g} {damping}: ratio {row['error_ratio']:.2f},"
                    f" time {row['time_ratio']:.1f}x",
                    flush=True,
                )
    print()
    print(markdown(rows))
    write_json(args.json, {"machine": machine(), "resolution": resolution, "rows": rows})


if __name__ == "__main__":
    main()
