#!/bin/bash
# The two-backbone table with the 5000-step pillar pairs (issue 31, item 2, the seed rule): every seed of the
# pillar model at 3000 steps, of the narrow-conv pillar model at 5000 steps (seeds 0-7; seed 0 in this folder,
# seed S in results/detector/mixed_5k_h32_seedS) and of the voxel model at 3000 steps, with the head's cost per
# seed, its mean, the seeds' spread and the cost's paired 95 % interval. Reads the evaluations' metrics.json only
# (run their evaluate.sh first).
set -e
P=results/detector/mixed_3k_seeds/metrics.json
V=results/detector/voxel_3k/metrics.json
V1=results/detector/voxel_3k_seed1/metrics.json
P5=("--entry" "pillar, 5000 steps, head 32" 0 results/detector/mixed_5k_h32/metrics.json
    "Pillars + Visibility, 5000 steps, head 32" "Pillars, 5000 steps, head 32")
for S in 1 2 3 4 5 6 7; do
    P5+=("--entry" "pillar, 5000 steps, head 32" $S results/detector/mixed_5k_h32_seed$S/metrics.json
         "Pillars + Visibility, 5000 steps, head 32, seed $S" "Pillars, 5000 steps, head 32, seed $S")
done
.venv/bin/python scripts/evaluate_detector_backbones.py \
    --entry "pillar, 3000 steps" 0 $P "Pillars + Visibility, 3000 steps" "Pillars, 3000 steps" \
    --entry "pillar, 3000 steps" 1 $P "Pillars + Visibility, 3000 steps, seed 1" "Pillars, 3000 steps, seed 1" \
    "${P5[@]}" \
    --entry "voxel, 3000 steps" 0 $V "Voxel + Visibility, 3000 steps" "Voxel, 3000 steps" \
    --entry "voxel, 3000 steps" 1 $V1 "Voxel + Visibility, 3000 steps, seed 1" "Voxel, 3000 steps, seed 1" \
    --out results/detector/mixed_5k_h32/backbones "$@"
