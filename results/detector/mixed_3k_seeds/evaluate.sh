#!/bin/bash
# The 3000-step pillar models, two seeds with and without the visibility head (issue 31, item 2: the seed rule),
# evaluated on the data/mixed test frames with the official metric, and their rows of the two-backbone table.
# Run from the repository root, after results/detector/mixed/make_dataset.sh. Training (3000 steps, one thread,
# the recipe of results/detector/mixed_3k; seed 0 with the head is models/detector_mixed_3k_w0.pt from there):
#   for S in 0 1; do for V in with without; do
#     OMP_NUM_THREADS=1 nice -n 3 .venv/bin/python scripts/train_detector.py --data data/mixed --out runs/detector_mixed_3k_s$S \
#       --variants $V --threads 1 --iters 3000 --seed $S --config '{"vis_occlusion_weight": 0}' \
#       --export(-without) models/detector_mixed_3k_{w0,no_head}{,_seed1}.pt
#   done; done
set -e
OMP_NUM_THREADS=1 nice -n 3 .venv/bin/python scripts/evaluate_detector_scenarios.py --threads 1 \
    --model "Pillars + Visibility, 3000 steps=models/detector_mixed_3k_w0.pt" \
    --model "Pillars, 3000 steps=models/detector_mixed_3k_no_head.pt" \
    --model "Pillars + Visibility, 3000 steps, seed 1=models/detector_mixed_3k_w0_seed1.pt" \
    --model "Pillars, 3000 steps, seed 1=models/detector_mixed_3k_no_head_seed1.pt" \
    --out results/detector/mixed_3k_seeds "$@"
M=results/detector/mixed_3k_seeds/metrics.json
.venv/bin/python scripts/evaluate_detector_backbones.py \
    --entry "pillar, 3000 steps" 0 $M "Pillars + Visibility, 3000 steps" "Pillars, 3000 steps" \
    --entry "pillar, 3000 steps" 1 $M "Pillars + Visibility, 3000 steps, seed 1" "Pillars, 3000 steps, seed 1" \
    --out results/detector/mixed_3k_seeds/backbones "$@"
