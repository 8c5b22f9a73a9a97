"""The whole training pipeline at a toy size: data, training, evaluation.

1. Generate training poses of the box beam (paper's Eq. 7: linear and Neo-Hookean
   equilibria under random force fields) into a dataset folder.
2. Train a small per-node MLP on them (PyTorch) and save it as a safe ``.npz``.
3. Run NNWarp with that net, plain linear elasticity and full FEM under gravity, and
   print their errors against full FEM.

A toy net trained on a few poses is no match for the shipped one; the point is the
pipeline, which the ``nnwarp data generate`` / ``nnwarp train`` / ``nnwarp compare``
commands run at full size.

Run: ``python examples/03_train_small_net.py`` (``--quick`` for a small, fast version).
"""

from __future__ import annotations

import sys
from pathlib import Path

from nnwarp.data.dataset import GenerationConfig
from nnwarp.data.poses import PoseConfig
from nnwarp.data.runner import generate_dataset
from nnwarp.data.training import train_dataset
from nnwarp.evaluate.compare import CompareConfig, markdown_table, run_comparison
from nnwarp.mesh.load import load_mesh
from nnwarp.nn.train import TrainConfig


def main(quick: bool = False, out: str | Path = "out/examples/03_train_small_net") -> dict:
    """Generate, train, evaluate; return the comparison result (see `run_comparison`)."""
    out = Path(out)
    poses, steps, epochs = (12, 4, 3) if quick else (400, 20, 20)
    config = GenerationConfig(
        poses=poses,
        pose=PoseConfig(material="neo-hookean", steps=steps),
        fields_per_shard=2,
        val_fraction=0.25,
        test_fraction=0.25 if quick else 0.1,
    )
    manifest = generate_dataset(config, out / "data", progress=not quick)
    print(f"dataset: {manifest['totals']['poses']} poses, {manifest['totals']['pairs']} pairs")
    net, history = train_dataset(
        out / "data",
        out / "net.npz",
        TrainConfig(hidden=(8, 8) if quick else (16, 16), epochs=epochs, threads=1),
        progress=not quick,
        plot=not quick,
    )
    print(f"net {net.layer_sizes}: validation MSE {history['val_mse'][-1]:.3e} (normalized)")
    mesh, anchors = load_mesh("beam", resolution=(12, 2, 2) if quick else (24, 4, 4))
    result = run_comparison(
        mesh, anchors, ["linear", "nnwarp"], CompareConfig(frames=10 if quick else 100), net
    )
    print(markdown_table(result))
    return result


if __name__ == "__main__":
    main(quick="--quick" in sys.argv)
