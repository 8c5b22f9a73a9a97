#!/usr/bin/env bash
# Recipe of the shipped family net, src/nnwarp/nn/nets/neo-hookean-family.npz: one
# dataset per member of the training family (nnwarp.data.family: the authors' beam, a
# table on four legs, an arch on two pillars, a standing column, the beam held at a middle
# band, an L), each with force directions over the whole sphere, 800 poses at most (40
# fields), seed 0; then the paper's network trained on all of them pooled. Run from the
# repository root (it uses .venv); meshes, datasets and the net go to ${DATA:-datasets}/.
set -euo pipefail
cd "$(dirname "$0")/.."
AUTHORS=${NNWARP_MESHES:-src/nnwarp/meshes}/nnwarp-authors
DATA=${DATA:-datasets}
WORKERS=${WORKERS:-2}
mkdir -p "$DATA/family"
common=(--material neo-hookean --poses 800 --seed 0 --directions sphere --workers "$WORKERS")
.venv/bin/nnwarp data generate "${common[@]}" --mesh "$AUTHORS/dummybar.1" \
  --anchors "$AUTHORS/dummybar.1.constraint.txt" --out "$DATA/family/beam-data"
sets=("$DATA/family/beam-data")
while IFS=$'\t' read -r name base anchors; do
  .venv/bin/nnwarp data generate "${common[@]}" --mesh "$base" --anchors "$anchors" \
    --out "$DATA/family/$name-data"
  sets+=("$DATA/family/$name-data")
done < <(.venv/bin/python -c "import sys
from nnwarp.data.family import write_family
for name, base, anchors in write_family(sys.argv[1]):
    print(name, base, anchors, sep='\t')" "$DATA/family")
.venv/bin/nnwarp train "${sets[@]}" --seed 0 --out "$DATA/neo-hookean-family.npz"
cp "$DATA/neo-hookean-family.npz" src/nnwarp/nn/nets/neo-hookean-family.npz
