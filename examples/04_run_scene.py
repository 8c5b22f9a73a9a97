"""Run the TOML scene beside this file (what ``nnwarp simulate 04_scene.toml`` does).

Run: ``python examples/04_run_scene.py`` (``--quick`` for a small, fast version).
"""

from __future__ import annotations

import sys
from pathlib import Path

from nnwarp.scene import Scene, SceneResult, run_scene

SCENE = Path(__file__).with_name("04_scene.toml")


def main(quick: bool = False, out: str | Path | None = None) -> SceneResult:
    """Run the scene (5 frames when quick); `out` replaces its output folder."""
    scene = Scene.from_toml(SCENE)
    if quick:
        scene = scene.with_overrides(frames=5)
    if out is not None:
        scene = scene.with_overrides(folder=out)
    result = run_scene(scene, progress=not quick)
    print(f"wrote {result.pvd} ({result.frames} frames)")
    return result


if __name__ == "__main__":
    main(quick="--quick" in sys.argv)
