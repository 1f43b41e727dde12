#!/bin/bash
# The paper's two-backbone table at the 3000-step schedule with every seed trained (issue 31, item 2): mAP with and
# without the head, the head's cost per seed, its mean, the seeds' spread and the cost's paired 95 % interval, the
# visibility AE by class and level. Reads the evaluations' metrics.json only (run their evaluate.sh first).
set -e
P=results/detector/mixed_3k_seeds/metrics.json
V=results/detector/voxel_3k/metrics.json
V1=results/detector/voxel_3k_seed1/metrics.json
.venv/bin/python scripts/evaluate_detector_backbones.py \
    --entry "pillar, 3000 steps" 0 $P "Pillars + Visibility, 3000 steps" "Pillars, 3000 steps" \
    --entry "pillar, 3000 steps" 1 $P "Pillars + Visibility, 3000 steps, seed 1" "Pillars, 3000 steps, seed 1" \
    --entry "voxel, 3000 steps" 0 $V "Voxel + Visibility, 3000 steps" "Voxel, 3000 steps" \
    --entry "voxel, 3000 steps" 1 $V1 "Voxel + Visibility, 3000 steps, seed 1" "Voxel, 3000 steps, seed 1" \
    --out results/detector/backbones_3k/table "$@"
