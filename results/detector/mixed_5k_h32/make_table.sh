#!/bin/bash
# The two-backbone table with the 5000-step pillar pairs (issue 31, item 2, the seed rule): every seed of the
# pillar model at 3000 steps, of the narrow-conv pillar model at 5000 steps and of the voxel model at 3000 steps,
# with the head's cost per seed, its mean, the seeds' spread and the cost's paired 95 % interval. Reads the
# evaluations' metrics.json only (run their evaluate.sh first).
set -e
P=results/detector/mixed_3k_seeds/metrics.json
P5=results/detector/mixed_5k_h32/metrics.json
P51=results/detector/mixed_5k_h32_seed1/metrics.json
P52=results/detector/mixed_5k_h32_seed2/metrics.json
P53=results/detector/mixed_5k_h32_seed3/metrics.json
P54=results/detector/mixed_5k_h32_seed4/metrics.json
P55=results/detector/mixed_5k_h32_seed5/metrics.json
P56=results/detector/mixed_5k_h32_seed6/metrics.json
P57=results/detector/mixed_5k_h32_seed7/metrics.json
V=results/detector/voxel_3k/metrics.json
V1=results/detector/voxel_3k_seed1/metrics.json
.venv/bin/python scripts/evaluate_detector_backbones.py \
    --entry "pillar, 3000 steps" 0 $P "Pillars + Visibility, 3000 steps" "Pillars, 3000 steps" \
    --entry "pillar, 3000 steps" 1 $P "Pillars + Visibility, 3000 steps, seed 1" "Pillars, 3000 steps, seed 1" \
    --entry "pillar, 5000 steps, head 32" 0 $P5 "Pillars + Visibility, 5000 steps, head 32" "Pillars, 5000 steps, head 32" \
    --entry "pillar, 5000 steps, head 32" 1 $P51 "Pillars + Visibility, 5000 steps, head 32, seed 1" "Pillars, 5000 steps, head 32, seed 1" \
    --entry "pillar, 5000 steps, head 32" 2 $P52 "Pillars + Visibility, 5000 steps, head 32, seed 2" "Pillars, 5000 steps, head 32, seed 2" \
    --entry "pillar, 5000 steps, head 32" 3 $P53 "Pillars + Visibility, 5000 steps, head 32, seed 3" "Pillars, 5000 steps, head 32, seed 3" \
    --entry "pillar, 5000 steps, head 32" 4 $P54 "Pillars + Visibility, 5000 steps, head 32, seed 4" "Pillars, 5000 steps, head 32, seed 4" \
    --entry "pillar, 5000 steps, head 32" 5 $P55 "Pillars + Visibility, 5000 steps, head 32, seed 5" "Pillars, 5000 steps, head 32, seed 5" \
    --entry "pillar, 5000 steps, head 32" 6 $P56 "Pillars + Visibility, 5000 steps, head 32, seed 6" "Pillars, 5000 steps, head 32, seed 6" \
    --entry "pillar, 5000 steps, head 32" 7 $P57 "Pillars + Visibility, 5000 steps, head 32, seed 7" "Pillars, 5000 steps, head 32, seed 7" \
    --entry "voxel, 3000 steps" 0 $V "Voxel + Visibility, 3000 steps" "Voxel, 3000 steps" \
    --entry "voxel, 3000 steps" 1 $V1 "Voxel + Visibility, 3000 steps, seed 1" "Voxel, 3000 steps, seed 1" \
    --out results/detector/mixed_5k_h32/backbones "$@"
