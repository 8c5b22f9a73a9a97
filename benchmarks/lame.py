"""Lame's thick-walled cylinder under internal pressure (plane strain), solved by
`nnwarp solve`'s library call on the shipped scene at several mesh sizes, against the
closed form (Timoshenko & Goodier, Sec. 28): u_r at the inner wall, its relative error
and the error's rate under refinement (linear tets: 2).

    python benchmarks/lame.py [--methods linear,full] [--levels 4] [--json FILE]
"""

from __future__ import annotations

import argparse
import math
import tempfile
from pathlib import Path

from common import ROOT, machine, write_json
from nnwarp.evaluate.analytic import lame_wall_error
from nnwarp.scene import Scene
from nnwarp.solve import solve_scene

SCENE = ROOT / "examples" / "scenes" / "lame_cylinder.toml"


def run(methods: list[str], levels: int) -> list[dict]:
    base = Scene.from_toml(SCENE)
    (a, b), mat = base.mesh.radii, base.material
    pressure = base.forces[0].params["pressure"]
    rows = []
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
                    + f", residual {r['relative_residual']:.2e}, {r['seconds']:.2f} s"
                )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--methods", default="linear,full")
    parser.add_argument("--levels", type=int, default=4)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    rows = run(args.methods.split(","), args.levels)
    if args.json:
        write_json(args.json, {"machine": machine(), "rows": rows})


if __name__ == "__main__":
    main()
