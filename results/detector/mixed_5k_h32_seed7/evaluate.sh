#!/bin/bash
# The pillar seed rule (issue 31, item 2), third try: the pillar models at 5000 steps with the narrow shared head
# conv of results/detector/mixed_3k_h32 ({"head_channels": 32}, the faster configuration), seed 7 with and without
# the visibility head, evaluated on the data/mixed test frames with the official metric; seed 0 is
# results/detector/mixed_5k_h32. Run from the repository root, after results/detector/mixed/make_dataset.sh.
# Training (5000 steps, one thread each, the two variants side by side):
#   for V in with without; do
#     OMP_NUM_THREADS=1 nice -n 3 .venv/bin/python scripts/train_detector.py --data data/mixed --out runs/pillar_5k_h32_s7_$V \
#       --variants $V --threads 1 --iters 5000 --seed 7 --config '{"vis_occlusion_weight": 0, "head_channels": 32}' \
#       --export(-without) models/detector_mixed_5k_h32{,_no_head}_seed7.pt
#   done
set -e
OMP_NUM_THREADS=1 nice -n 3 .venv/bin/python scripts/evaluate_detector_scenarios.py --threads 1 \
    --model "Pillars + Visibility, 5000 steps, head 32, seed 7=models/detector_mixed_5k_h32_seed7.pt" \
    --model "Pillars, 5000 steps, head 32, seed 7=models/detector_mixed_5k_h32_no_head_seed7.pt" \
    --out results/detector/mixed_5k_h32_seed7 "$@"
