"""The trajectory suite (issue 19, the paper's Fig. 15): one node's displacement over
time for every method against full Neo-Hookean FEM, on the beam, a T and the dragon.

Newmark and implicit Euler at dt = 1/30 and 1/150 s; a gravity drop from rest and the
free vibration after release from the loaded pose (see `nnwarp.evaluate.dynamics`).
Prints one row per run and method (mean and last-frame error, dominant frequency and
logarithmic decrement beside full FEM's, phase lag at 3 s, ms a frame) and NNWarp's
frequency and decrement ratios to full FEM's with its default dynamics fix ("auto":
warp-energy-turn; the row "nnwarp") and with each of --fixes ("none": the paper's NNWarp,
the row "nnwarp+none"); writes the overlaid trajectory plots into --out. Full and
co-rotational FEM damp with the step's tangent stiffness (rotation invariant).

The decrement is each method's own, from the swings between its successive extrema
(`nnwarp.evaluate.dynamics.oscillation`): no static equilibrium is involved, and it is
"-" (null in the JSON) where a run holds fewer than 3 extrema (t = 0 counts: the body
starts at rest), as the 3 s runs of the beam do (one swing: 0.27 Hz drop, 0.20 Hz
release).

    python benchmarks/dynamics.py [--quick | --tiny] [--json FILE] [--out DIR]
        [--cases beam,T,dragon] [--refine K] [--fixes none,warp-energy,warp-inertia]
        [--no-corotational] [--scenarios drop,release]
        [--integrators newmark,implicit-euler] [--steps 30,150,100]

--cases, --scenarios, --integrators and --steps pick runs of the mode's suite (default
the full suite; --quick: the beam, dt 1/30 s; --tiny: a small box, Newmark 1/30 s); a
choice the mode does not run, or filters that leave no run, are an error naming the
mode's runs.
"""

from __future__ import annotations

import interrupt_guard  # noqa: F401 - first: Ctrl-C in the imports below is one line

# isort: split
import math
import sys
import time

from common import Figures, add_json_option, count, names, parser, run
from nnwarp.evaluate.dynamics import (
    SCENARIOS,
    default_variants,
    markdown_table,
    plot_run,
    run_case,
    run_name,
    suite,
    without_signals,
)
from nnwarp.files import check_output_folder
from nnwarp.sim.dynamics_fix import DYNAMICS_FIX_CHOICES

MODES = {"full": {}, "quick": {"quick": True}, "tiny": {"tiny": True}}
"""The suite's modes: `suite`'s arguments."""


def _steps(r: object) -> str:
    """A run's time step as the --steps filter names it: 1/dt."""
    return str(round(1 / r.dt))


def _filters() -> dict[str, tuple[str, object]]:
    """--option -> (what it names, the run's or case's value it filters on)."""
    return {
        "cases": ("case", lambda case, r: case.name),
        "scenarios": ("scenario", lambda case, r: r.scenario),
        "integrators": ("integrator", lambda case, r: r.integrator),
        "steps": ("time step (1/dt)", lambda case, r: _steps(r)),
    }


def _known() -> dict[str, list[str]]:
    """Per filter, every value some mode's suite runs (the argparse choices)."""
    known: dict[str, list[str]] = {k: [] for k in _filters()}
    for kwargs in MODES.values():
        for case, runs in suite(**kwargs):
            for r in runs:
                for key, (_, value) in _filters().items():
                    v = value(case, r)
                    if v not in known[key]:
                        known[key].append(v)
    known["scenarios"] = [s for s in SCENARIOS if s in known["scenarios"]]
    return known


def fixes(text: str) -> list[str]:
    """An argparse type: comma-separated dynamics fixes (``''``: none)."""
    return names(DYNAMICS_FIX_CHOICES, "dynamics fix")(text) if text.strip() else []


def select(args, ap) -> list[tuple[object, object]]:
    """The (case, run) pairs of the mode's suite that pass the filters; a filter value
    the mode does not run, or filters that leave nothing, are a usage error."""
    mode = "tiny" if args.tiny else "quick" if args.quick else "full"
    pairs = [(case, r) for case, runs in suite(**MODES[mode]) for r in runs]
    flag = {"full": "the full suite", "quick": "--quick", "tiny": "--tiny"}[mode]
    for key, (what, value) in _filters().items():
        wanted = getattr(args, key)
        offered = list(dict.fromkeys(value(c, r) for c, r in pairs))
        bad = [w for w in wanted or () if w not in offered]
        if bad:
            ap.error(
                f"argument --{key}: {flag} runs no {what} {', '.join(map(repr, bad))};"
                f" choose from {', '.join(offered)}"
            )
    chosen = [
        (c, r)
        for c, r in pairs
        if all(
            getattr(args, key) is None or value(c, r) in getattr(args, key)
            for key, (_, value) in _filters().items()
        )
    ]
    if not chosen:
        runs = []
        for name in dict.fromkeys(c.name for c, _ in pairs):
            mine = [(c, r) for c, r in pairs if c.name == name]
            parts = [
                ", ".join(dict.fromkeys(value(c, r) for c, r in mine))
                for key, (_, value) in _filters().items()
                if key != "cases"
            ]
            runs.append(f"{name} ({parts[0]}; {parts[1]}; 1/dt {parts[2]})")
        ap.error(
            f"--cases, --scenarios, --integrators and --steps leave no run; {flag} runs"
            f" {'; '.join(runs)}"
        )
    return chosen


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


def main() -> None:
    """Run the suite and print its tables."""
    known = _known()
    p = parser(__doc__)
    mode = p.add_mutually_exclusive_group()
    mode.add_argument(
        "--quick", action="store_true", help="the beam only, dt 1/30 s, 3 s (about 1.5 min)"
    )
    mode.add_argument("--tiny", action="store_true", help="a 12 x 2 x 2 box, 0.5 s (the tests')")
    add_json_option(p, "the runs and their curves")
    p.add_argument("--out", default=None, help="folder for the trajectory plots")
    p.add_argument(
        "--cases",
        type=names(known["cases"], "case"),
        default=None,
        help=f"comma-separated cases (default all of the mode's: {','.join(known['cases'])})",
    )
    p.add_argument(
        "--refine",
        type=count(0),
        default=None,
        help="iterations of the refined rows (0: none; default 2, --tiny 1)",
    )
    p.add_argument(
        "--fixes",
        type=fixes,
        default="none,warp-energy,warp-inertia",
        help="dynamics fixes of the extra NNWarp rows beside the default one"
        " (comma-separated; none: the paper's NNWarp; '': no such rows)",
    )
    p.add_argument("--no-corotational", action="store_true", help="leave co-rotational FEM out")
    p.add_argument(
        "--scenarios",
        type=names(known["scenarios"], "scenario"),
        default=None,
        help="only these scenarios (drop,release)",
    )
    p.add_argument(
        "--integrators",
        type=names(known["integrators"], "integrator"),
        default=None,
        help=f"only these integrators ({','.join(known['integrators'])})",
    )
    p.add_argument(
        "--steps",
        type=names(known["steps"], "time step (1/dt)"),
        default=None,
        help=f"only these time steps, as 1/dt ({','.join(known['steps'])})",
    )
    args = p.parse_args()
    out = check_output_folder(args.out, "--out") if args.out else None
    chosen = select(args, p)
    refine = args.refine if args.refine is not None else 1 if args.tiny else 2
    variants = default_variants(refine, args.fixes, corotational=not args.no_corotational)
    say = lambda line: print(line, file=sys.stderr, flush=True)  # noqa: E731
    t0 = time.perf_counter()
    results: list[dict] = []
    report = Figures(
        "dynamics",
        args.json,
        seconds=lambda: time.perf_counter() - t0,
        refine=refine,
        fixes=args.fixes,
        runs=results,
        summary=lambda: [without_signals(r) for r in results],
    )
    for case, r in chosen:
        say(f"{case.name}: {r.label}")
        res = run_case(case, r, variants, progress=say)
        results.append(res)
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
            print(f"wrote {plot_run(res, out / (run_name(res) + '.png'))}")
    seconds = time.perf_counter() - t0
    print(markdown_table(results))
    print()
    print(ratios(results, args.fixes))
    print(f"\n{len(results)} runs in {seconds:.0f} s")
    report.write()


if __name__ == "__main__":
    run(main)
