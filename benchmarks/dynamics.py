"""The trajectory suite (issue 19, the paper's Fig. 15): one node's displacement over
time for every method against full Neo-Hookean FEM, with Newmark and implicit Euler at
dt = 1/30 and 1/150 s, on the beam, a T and the dragon; a gravity drop from rest and the
free vibration after release from the loaded pose (see `nnwarp.evaluate.dynamics`).
Prints one row per run and method (mean and last-frame error, dominant frequency and
logarithmic decrement beside full FEM's, phase lag at 3 s, ms a frame) and NNWarp's
frequency and decrement ratios to full FEM's with its default dynamics fix ("auto":
warp-energy-turn; the row "nnwarp") and with each of --fixes ("none": the paper's NNWarp,
the row "nnwarp+none"); writes the overlaid trajectory plots into --out. Full and
co-rotational FEM damp with the step's tangent stiffness (rotation invariant).

    python benchmarks/dynamics.py [--quick | --tiny] [--json FILE] [--out DIR]
        [--cases beam,T,dragon] [--refine K] [--fixes none,warp-energy,warp-inertia]
        [--no-corotational] [--scenarios drop,release] [--integrators newmark,...]
        [--steps 30,150,100]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from common import machine
from nnwarp.evaluate.dynamics import (
    default_variants,
    markdown_table,
    plot_run,
    run_case,
    run_name,
    suite,
    without_signals,
)
from nnwarp.files import atomic_write_bytes


def _ratio(a: float, b: float) -> str:
    return "-" if not (math.isfinite(a) and math.isfinite(b) and b) else f"{a / b:.3f}"


def ratios(results: list[dict], fixes: list[str]) -> str:
    """NNWarp's (and each fix's) frequency and log-decrement ratios to full FEM's."""
    keys = ["nnwarp", *(f"nnwarp+{f}" for f in fixes)]
    lines = [
        "| run | " + " | ".join(f"{k}: Hz, log dec. ratio" for k in keys) + " |",
        "|---|" + "---|" * len(keys),
    ]
    for res in results:
        f = res["full"]
        cells = []
        for k in keys:
            r = res["methods"].get(k, {})
            if "frequency" not in r:
                cells.append("-")
                continue
            hz = _ratio(r["frequency"], f["frequency"])
            dec = _ratio(r["log_decrement"], f["log_decrement"])
            cells.append(f"{hz}, {dec}")
        lines.append(f"| {run_name(res)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _wanted(run: object, args: argparse.Namespace) -> bool:
    """Whether a run passes the --scenarios, --integrators and --steps filters."""
    checks = (
        (args.scenarios, run.scenario),
        (args.integrators, run.integrator),
        (args.steps, str(round(1 / run.dt))),
    )
    return all(want is None or got in want.split(",") for want, got in checks)


def main(argv: list[str] | None = None) -> int:
    """Run the suite and print its tables."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--quick", action="store_true", help="the beam only, dt 1/30 s, 3 s (about 1.5 min)"
    )
    p.add_argument("--tiny", action="store_true", help="a 12 x 2 x 2 box, 0.5 s (the tests')")
    p.add_argument("--json", default=None, help="write the runs and their curves here")
    p.add_argument("--out", default=None, help="folder for the trajectory plots")
    p.add_argument("--cases", default=None, help="comma-separated case names (default all)")
    p.add_argument("--refine", type=int, default=2, help="iterations of the refined rows")
    p.add_argument(
        "--fixes",
        default="none,warp-energy,warp-inertia",
        help="dynamics fixes of the extra NNWarp rows beside the default one"
        " (comma-separated; none: the paper's NNWarp; '': no such rows)",
    )
    p.add_argument("--no-corotational", action="store_true", help="leave co-rotational FEM out")
    p.add_argument("--scenarios", default=None, help="only these scenarios (drop,release)")
    p.add_argument("--integrators", default=None, help="only these integrators")
    p.add_argument("--steps", default=None, help="only these time steps, as 1/dt (30,150,100)")
    args = p.parse_args(argv)
    refine = 1 if args.tiny and args.refine == 2 else args.refine
    fixes = [f.strip() for f in args.fixes.split(",") if f.strip()]
    variants = default_variants(refine, fixes, corotational=not args.no_corotational)
    only = set(args.cases.split(",")) if args.cases else None
    say = lambda line: print(line, file=sys.stderr, flush=True)  # noqa: E731
    out = Path(args.out) if args.out else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    results = []
    for case, runs in suite(quick=args.quick, tiny=args.tiny):
        if only is not None and case.name not in only:
            continue
        for run in runs:
            if not _wanted(run, args):
                continue
            say(f"{case.name}: {run.label}")
            res = run_case(case, run, variants, progress=say)
            results.append(res)
            if out is not None:
                print(f"wrote {plot_run(res, out / (run_name(res) + '.png'))}")
    seconds = time.perf_counter() - t0
    print(markdown_table(results))
    print()
    print(ratios(results, fixes))
    print(f"\n{len(results)} runs in {seconds:.0f} s")
    if args.json:
        payload = {
            "machine": machine(),
            "seconds": seconds,
            "runs": results,
            "summary": [without_signals(r) for r in results],
        }
        atomic_write_bytes(Path(args.json), json.dumps(payload, indent=1).encode())
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
