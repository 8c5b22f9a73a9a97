"""Lame's thick-walled cylinder under internal pressure (plane strain), solved by
`nnwarp solve`'s library call on the shipped scene at several mesh sizes, against the
closed form (Timoshenko & Goodier, Sec. 28): u_r at the inner wall, its relative error
and the error's rate under refinement (linear tets: 2).

    python benchmarks/lame.py [--methods linear,full] [--levels 4] [--json FILE]
"""

from __future__ import annotations

import interrupt_guard  # noqa: F401 - first: Ctrl-C in the imports below is one line

# isort: split
import math
import tempfile
from pathlib import Path

from common import ROOT, Figures, add_json_option, count, names, parser, run
from nnwarp.evaluate.analytic import lame_wall_error
from nnwarp.scene import ANCHORED_METHODS, Scene
from nnwarp.sim.registry import METHODS
from nnwarp.solve import solve_scene

SCENE = ROOT / "examples" / "scenes" / "lame_cylinder.toml"


KNOWN = [m for m in METHODS if m not in ANCHORED_METHODS]
"""--methods: the registered methods that solve this scene. The quarter cylinder is held
by symmetry (per-component) constraints alone, so NNWarp, whose features measure the
distance to fully anchored nodes, and with it "rotated" and `nnwarp.solve`'s "auto" (an
NNWarp pose) refuse it (`nnwarp.scene.ANCHORED_METHODS`)."""


def sweep(methods: list[str], levels: int, rows: list[dict]) -> None:
    """Solve the scene by each method at ``levels`` mesh sizes, appending a row (and
    printing a line) per solve."""
    base = Scene.from_toml(SCENE)
    (a, b), mat = base.mesh.radii, base.material
    pressure = base.forces[0].params["pressure"]
    with tempfile.TemporaryDirectory() as tmp:
        for method in methods:
            previous = None
            for level in range(levels):
                res = (4 * 2**level, 6 * 2**level, 1)
                scene = base.with_overrides(resolution=list(res))
                result = solve_scene(scene, method, Path(tmp) / f"{method}{level}")
                err = lame_wall_error(result.mesh, result.u, a, b, pressure, mat.young, mat.poisson)
                rate = None
                if previous is not None:
                    rate = math.log2(abs(previous) / abs(err["relative_error"]))
                previous = err["relative_error"]
                rows.append(
                    {
                        "method": method,
                        "resolution": list(res),
                        **err,
                        "rate": rate,
                        "relative_residual": result.residual.relative,
                        "seconds": result.seconds,
                    }
                )
                r = rows[-1]
                print(
                    f"{method:8s} {res[0]:3d} x {res[1]:3d} x 1: u_r(a) = {r['u_r']:.6e}"
                    f" (Lame {r['u_r_reference']:.6e}), error {100 * r['relative_error']:+.3f} %"
                    + (f", rate {rate:.2f}" if rate is not None else "")
                    + f", residual {r['relative_residual']:.2e}, {r['seconds']:.2f} s",
                    flush=True,
                )


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument(
        "--methods",
        type=names(KNOWN, "method"),
        default="linear,full",
        help=f"comma-separated, from {', '.join(KNOWN)}",
    )
    ap.add_argument(
        "--levels",
        type=count(1),
        default=4,
        help="mesh sizes, each twice as fine as the last (4 x 6 x 1 cells first)",
    )
    add_json_option(ap)
    args = ap.parse_args()
    report = Figures("lame", args.json, rows=[])
    sweep(args.methods, args.levels, report.rows)
    report.write()


if __name__ == "__main__":
    run(main)
