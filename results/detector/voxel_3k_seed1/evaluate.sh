#!/bin/bash
# The voxel models at the 3000-step schedule, seed 1 (issue 31, item 2: the seed rule on the second backbone),
# evaluated on the data/mixed test frames with the official metric (seed 0: results/detector/voxel_3k; the table of
# every 3000-step seed: results/detector/backbones_3k/make_table.sh). Run from the repository root, after
# results/detector/mixed/make_dataset.sh. Training (3000 steps, one thread):
#   for V in with without; do
#     OMP_NUM_THREADS=1 nice -n 15 .venv/bin/python scripts/train_detector.py --data data/mixed --out runs/voxel_3k_s1 \
#       --variants $V --threads 1 --iters 3000 --seed 1 --config '{"encoder": "voxel"}' \
#       --export(-without) models/detector_voxel_3k{,_no_head}_seed1.pt
#   done
set -e
OMP_NUM_THREADS=1 nice -n 3 .venv/bin/python scripts/evaluate_detector_scenarios.py --threads 1 \
    --model "Voxel + Visibility, 3000 steps, seed 1=models/detector_voxel_3k_seed1.pt" \
    --model "Voxel, 3000 steps, seed 1=models/detector_voxel_3k_no_head_seed1.pt" \
    --out results/detector/voxel_3k_seed1 "$@"
