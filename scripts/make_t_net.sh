#!/usr/bin/env bash
# Recipe of the T-trained Neo-Hookean net (the paper's Figs. 9-11: one net serves shapes
# whose domain graph is isomorphic to the training model's). The T is the generated
# `beam_shape("T")` turned like the training beam (`nnwarp.evaluate.isomorphism.
# training_t`: stem [-3,3] x [-0.5,0.5]^2 at 24 x 4 x 4 cells, the default `--mesh beam`
# resolution; crossbar 5 long at the x = -3 end; anchored at the stem's x = +3 face like
# the authors' beam). Data and training settings are those of make_shipped_nets.sh
# (3400 poses upper bound, seed 0, the paper's network); then the net is copied into the
# package as neo-hookean-T.npz. Run from the repository root (it uses .venv); the mesh,
# dataset and net go to ${DATA:-datasets}/.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${DATA:-datasets}
WORKERS=${WORKERS:-2}
mkdir -p "$DATA/T-mesh"
.venv/bin/python -c "import sys; from nnwarp.evaluate.isomorphism import write_training_t
print(write_training_t(sys.argv[1]))" "$DATA/T-mesh/beam_T"
.venv/bin/nnwarp data generate --material neo-hookean --poses 3400 --seed 0 \
  --mesh "$DATA/T-mesh/beam_T" --anchors "x > 2.999" \
  --workers "$WORKERS" --out "$DATA/neo-hookean-T"
.venv/bin/nnwarp train "$DATA/neo-hookean-T" --seed 0 --out "$DATA/neo-hookean-T.npz"
cp "$DATA/neo-hookean-T.npz" src/nnwarp/nn/nets/neo-hookean-T.npz
