"""NNWarp beyond its training coverage on the authors' beam (Luo et al. 2020, Figs. 18-19).

The shipped Neo-Hookean net (E = 1e4, nu = 0.3, density 1) against the static full FEM
ground truth: a magnitude sweep of one in-range direction from ~0 to 200% of the
training coverage's top magnitude and a direction sweep (b from 0 to pi by default) at
60% of each direction's top, for NNWarp under each coverage policy (clamp, warn =
unclamped net, fallback = modal warping outside coverage), modal warping of NNWarp's
linear pose and plain linear FEM. Prints Markdown tables (relative L2 errors, % of nodes
outside coverage, the largest error beyond coverage per method) and writes
error_vs_magnitude.png and error_vs_direction.png (see `nnwarp.evaluate.extrapolation`).

    python benchmarks/extrapolation.py [--json FILE] [--out DIR] [--quick] [--sweep beta|alpha]

Each load's row of `nnwarp.evaluate.extrapolation.run_study` is kept as it is done (and
printed, on stderr): Ctrl-C or SIGTERM ends the run with the loads done so far in --json
(marked "interrupted"; a sweep cut short has its rows only, without the summary and
plots of a whole run).
"""

from __future__ import annotations

import interrupt_guard  # noqa: F401 - first: Ctrl-C in the imports below is one line

# isort: split
import math
import sys

import numpy as np

from common import Figures, add_json_option, parser, run
from nnwarp.evaluate.extrapolation import markdown_table, run_study, to_json
from nnwarp.files import check_output_folder


def main() -> None:
    """Run the study and print its tables."""
    p = parser(__doc__)
    add_json_option(p, "the results")
    p.add_argument("--out", default="out/extrapolation", help="folder for the plots")
    p.add_argument("--quick", action="store_true", help="fewer magnitudes and directions")
    p.add_argument(
        "--sweep",
        choices=("beta", "alpha"),
        default="beta",
        help="angle of the direction sweep: b in [0, pi] or a in [-pi/2, pi]",
    )
    args = p.parse_args()
    check_output_folder(args.out, "--out")
    angles = None
    if args.sweep == "alpha":
        angles = [float(v) for v in np.linspace(-0.5 * math.pi, math.pi, 4 if args.quick else 10)]
    report = Figures("extrapolation", args.json, magnitude={"rows": []}, direction={"rows": []})
    result = run_study(
        quick=args.quick,
        out=args.out,
        sweep=args.sweep,
        angles=angles,
        progress=lambda line: print(line, file=sys.stderr, flush=True),
        on_row=lambda sweep, row: report[sweep]["rows"].append(row),
    )
    print(markdown_table(result))
    print(f"\nplots: {', '.join(result['plots'])}; {result['seconds']:.1f} s")
    report.write(**to_json(result))


if __name__ == "__main__":
    run(main)
