#!/bin/bash
# The voxel models at the 3000-step schedule (issue 31, item 2: the seed rule on the second backbone), evaluated on
# the data/mixed test frames with the official metric beside the 3000-step pillar models of
# results/detector/mixed_3k_seeds. Run from the repository root, after results/detector/mixed/make_dataset.sh.
# Training (3000 steps, one thread, ~1.4 s per step here; seed 0 so far):
#   for V in with without; do
#     OMP_NUM_THREADS=1 nice -n 15 .venv/bin/python scripts/train_detector.py --data data/mixed --out runs/voxel_3k_s0 \
#       --variants $V --threads 1 --iters 3000 --seed 0 --config '{"encoder": "voxel"}' \
#       --export(-without) models/detector_voxel_3k{,_no_head}.pt
#   done
set -e
OMP_NUM_THREADS=1 nice -n 3 .venv/bin/python scripts/evaluate_detector_scenarios.py --threads 1 \
    --model "Voxel + Visibility, 3000 steps=models/detector_voxel_3k.pt" \
    --model "Voxel, 3000 steps=models/detector_voxel_3k_no_head.pt" \
    --out results/detector/voxel_3k "$@"
P=results/detector/mixed_3k_seeds/metrics.json
.venv/bin/python scripts/evaluate_detector_backbones.py \
    --entry "pillar, 3000 steps" 0 $P "Pillars + Visibility, 3000 steps" "Pillars, 3000 steps" \
    --entry "pillar, 3000 steps" 1 $P "Pillars + Visibility, 3000 steps, seed 1" "Pillars, 3000 steps, seed 1" \
    --entry "voxel, 3000 steps" 0 results/detector/voxel_3k/metrics.json "Voxel + Visibility, 3000 steps" "Voxel, 3000 steps" \
    --out results/detector/voxel_3k/backbones "$@"
