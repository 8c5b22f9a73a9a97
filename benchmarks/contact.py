"""Contact figures (issue 22): the soft beam of examples/scenes/beam_on_{plane,sphere,box}
.toml under linear, NNWarp and full FEM with the same contact model.

For each scene and method: the deepest penetration of any node after any step (the
issue's measure, relative to the beam's length), the deepest one the projection removed
within a step, the settled kinetic energy, the frame cost with contact and without it
(the same simulator stepped without colliders), and the settled pose's relative L2
displacement error against full FEM's.

    OPENBLAS_NUM_THREADS=1 python benchmarks/contact.py --resolution 24,4,4 --frames 600 \\
        --json out/contact.json
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from nnwarp.contact.simulator import ContactSimulator
from nnwarp.scene import Scene, scene_setup
from nnwarp.sim.registry import build
from nnwarp.sim.run import run_simulation

SCENES = Path(__file__).resolve().parents[1] / "examples" / "scenes"
METHODS = ("linear", "nnwarp", "full")


def measure(
    name: str,
    resolution: list[int],
    frames: int,
    timing_frames: int,
    friction: float | None,
    young: float | None = None,
) -> dict[str, dict[str, float]]:
    """The figures of one scene (``beam_on_<name>.toml``), per method; ``young``
    replaces the scene's Young's modulus."""
    scene = Scene.from_toml(SCENES / f"beam_on_{name}.toml").with_overrides(resolution=resolution)
    if young is not None:
        scene = scene.with_overrides(young=young)
    specs = scene.colliders
    if friction is not None:
        specs = tuple(replace(s, friction=friction) for s in specs)
    colliders = [s.build(scene.resolve) for s in specs]
    setup = scene_setup(scene)
    X = setup.mesh.X
    length = float(np.ptp(X, axis=0).max())
    f = setup.forces()
    out: dict[str, dict[str, float]] = {}
    poses = {}
    for method in METHODS:
        sim = ContactSimulator(build(method, setup), colliders)
        worst = [0.0]

        def after_step(k, before, new, forces, worst=worst):
            x = X + new.u
            depth = max(-float(c.signed_distance(x)[0].min()) for c in colliders)
            worst[0] = max(worst[0], depth)

        t0 = time.perf_counter()
        r = run_simulation(sim, f, frames, after_step=after_step)
        wall = time.perf_counter() - t0
        free = run_simulation(build(method, setup), f, timing_frames)
        poses[method] = r.state.u
        out[method] = {
            "penetration": worst[0] / length,
            "depth_removed": sim.max_depth / length,
            "contact_nodes": int(sim.last.nodes.size),
            "kinetic_energy_end": float(r.kinetic_energy[-1]),
            "ms_with_contact": 1e3 * float(np.median(r.seconds)),
            "ms_without": 1e3 * float(np.median(free.seconds)),
            "seconds": wall,
        }
        print(name, method, json.dumps(out[method]), flush=True)
    ref = poses["full"]
    for method in METHODS:
        error = float(np.linalg.norm(poses[method] - ref) / np.linalg.norm(ref))
        out[method]["error_vs_full"] = error
        out[method]["full_out_of_plane"] = float(np.abs((X + ref)[:, 2]).max())
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--resolution", default="24,4,4", help="beam cells, e.g. 12,2,2")
    parser.add_argument("--frames", type=int, default=600, help="frames of each run")
    parser.add_argument("--timing-frames", type=int, default=100, help="frames without contact")
    parser.add_argument("--friction", type=float, default=None, help="replace the scenes' mu")
    parser.add_argument("--scenes", default="plane,sphere,box")
    parser.add_argument("--young", type=float, default=None, help="replace the scenes' E (Pa)")
    parser.add_argument("--json", type=Path, default=None, help="write the figures here")
    args = parser.parse_args()
    resolution = [int(r) for r in args.resolution.split(",")]
    results = {
        name: measure(name, resolution, args.frames, args.timing_frames, args.friction, args.young)
        for name in args.scenes.split(",")
    }
    for name, rows in results.items():
        for method, row in rows.items():
            print(
                f"{name:6s} {method:7s} penetration {100 * row['penetration']:.3f} % L"
                f"  removed {100 * row['depth_removed']:.2f} % L"
                f"  error vs full {100 * row['error_vs_full']:.1f} %"
                f"  frame {row['ms_with_contact']:.2f} ms (without {row['ms_without']:.2f} ms)"
                f"  KE end {row['kinetic_energy_end']:.1e}"
            )
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(
            json.dumps(
                {"args": vars(args) | {"json": str(args.json)}, "results": results}, indent=1
            )
        )


if __name__ == "__main__":
    main()
