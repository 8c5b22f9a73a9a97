#!/usr/bin/env bash
# Recipe of the nets shipped in src/nnwarp/nn/nets/: for each material, a paper-sized
# training set on the authors' beam (seed 0), the paper's network and training, then the
# net file copied into the package. Run from the repository root after `make demo` or
# `make test` (it uses .venv); datasets go to ${DATA:-datasets}/.
set -euo pipefail
cd "$(dirname "$0")/.."
AUTHORS=${NNWARP_MESHES:-src/nnwarp/meshes}/nnwarp-authors
DATA=${DATA:-datasets}
WORKERS=${WORKERS:-2}
for material in neo-hookean corotational stvk; do
  .venv/bin/nnwarp data generate --material "$material" --poses 3400 --seed 0 \
    --mesh "$AUTHORS/dummybar.1" --anchors "$AUTHORS/dummybar.1.constraint.txt" \
    --workers "$WORKERS" --out "$DATA/$material"
  .venv/bin/nnwarp train "$DATA/$material" --seed 0 --out "$DATA/$material.npz"
  cp "$DATA/$material.npz" "src/nnwarp/nn/nets/$material.npz"
done
