#!/bin/bash
# the evaluation of results/detector/mixed_3k: the 3000-step mixed models beside the 1000-step ones; from the
# repository root, after results/detector/mixed/make_dataset.sh. Training (about 45 min each at nice 12, load 4):
#   .venv/bin/python scripts/train_detector.py --data data/mixed --out runs/detector_mixed_3k_w$W --variants with \
#       --threads 1 --iters 3000 --config "{\"vis_occlusion_weight\": $W}" --export models/detector_mixed_3k_w$W.pt
set -e
OMP_NUM_THREADS=1 nice -n 12 .venv/bin/python scripts/evaluate_detector_scenarios.py --threads 1 --force \
    --model "Pillars + Visibility, 1000 steps=models/detector_mixed.pt" \
    --model "Pillars + Visibility, occlusion-weighted (w 4), 1000 steps=models/detector_mixed_w4.pt" \
    --model "Pillars + Visibility, 3000 steps, w 0=models/detector_mixed_3k_w0.pt" \
    --model "Pillars + Visibility, 3000 steps, w 4=models/detector_mixed_3k_w4.pt" \
    --out results/detector/mixed_3k
