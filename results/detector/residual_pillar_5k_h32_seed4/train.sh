#!/bin/bash
# The residual visibility head (issue 31, item 1), residual seed 0, on the 5000-step narrow-conv pillar detector of
# seed 4 (results/detector/mixed_5k_h32_seed4; the detector is committed as models/detector_mixed_5k_h32_seed4.pt;
# its evaluate.sh has the training commands). Run from the repository root, after
# results/detector/mixed/make_dataset.sh. The script writes the head as residual.pt here; it is committed as
# models/residual_on_detector_mixed_5k_h32_seed4.pt. Run on 2026-12-24 with --threads 2 (and --force, which the
# output check then needed for this script in the folder; it no longer does).
set -e
OMP_NUM_THREADS=1 nice -n 10 .venv/bin/python scripts/train_residual.py --model models/detector_mixed_5k_h32_seed4.pt \
    --out results/detector/residual_pillar_5k_h32_seed4 --work runs/residual_5k_h32_seed4 "$@"
