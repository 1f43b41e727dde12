#!/bin/bash
# The paper's second-backbone table (issue 31, item 2): the SECOND-style voxel models evaluated on the same
# data/mixed test frames, with the same official metric, as the pillar models of results/detector/mixed (whose
# metrics.json is read as it is: the same frames and evaluation code), the head's inference time on both
# backbones, and the table. Run from the repository root, after results/detector/mixed/make_dataset.sh.
# Training (1000 steps, the pillar "mixed" models' recipe; ~2.2 CPU s/step, one thread; resumable with --resume):
#   for S in 0 1; do for V in with without; do
#     OMP_NUM_THREADS=1 nice -n 10 .venv/bin/python scripts/train_detector.py --data data/mixed --out runs/voxel_s$S \
#       --variants $V --threads 1 --iters 1000 --seed $S --config '{"encoder": "voxel"}' \
#       --export(-without) models/detector_voxel{,_no_head}{,_seed1}.pt
#   done; done
# Seeds present are evaluated: seed 0 always, seed 1 where models/detector_voxel_seed1.pt and _no_head_seed1.pt exist.
set -e
MODELS=(--model "Voxel + Visibility=models/detector_voxel.pt" --model "Voxel=models/detector_voxel_no_head.pt")
ENTRIES=(--entry pillar 0 results/detector/mixed/metrics.json "Pillars + Visibility" "Pillars"
         --entry pillar 1 results/detector/mixed/metrics.json "Pillars + Visibility, seed 1" "Pillars, seed 1"
         --entry voxel 0 results/detector/voxel/metrics.json "Voxel + Visibility" "Voxel")
if [ -f models/detector_voxel_seed1.pt ] && [ -f models/detector_voxel_no_head_seed1.pt ]; then
    MODELS+=(--model "Voxel + Visibility, seed 1=models/detector_voxel_seed1.pt"
             --model "Voxel, seed 1=models/detector_voxel_no_head_seed1.pt")
    ENTRIES+=(--entry voxel 1 results/detector/voxel/metrics.json "Voxel + Visibility, seed 1" "Voxel, seed 1")
fi
OMP_NUM_THREADS=1 nice -n 5 .venv/bin/python scripts/evaluate_detector_scenarios.py --threads 1 "${MODELS[@]}" \
    --out results/detector/voxel "$@"
OMP_NUM_THREADS=1 nice -n 5 .venv/bin/python scripts/bench_detector_head.py --frames 60 --passes 3 \
    --model "pillar=models/detector_mixed.pt,models/detector_mixed_no_head.pt" \
    --model "voxel=models/detector_voxel.pt,models/detector_voxel_no_head.pt" --out results/detector/voxel/bench_head.json "$@"
.venv/bin/python scripts/evaluate_detector_backbones.py "${ENTRIES[@]}" --bench results/detector/voxel/bench_head.json \
    --out results/detector/voxel/backbones "$@"
