#!/bin/bash
# A faster pillar configuration (issue 31, "done when": inference at most 25 ms per frame): the shared 3x3 head
# conv with 32 output channels instead of 64 ({"head_channels": 32}; the conv was ~43 % of the frame's
# multiply-adds), trained with the 3000-step recipe of results/detector/mixed_3k_seeds, seed 0, with the head;
# evaluated beside the standard seed-0 model on the data/mixed test frames, official metric. Run from the
# repository root, after results/detector/mixed/make_dataset.sh. Training (3000 steps, one thread):
#   OMP_NUM_THREADS=1 nice -n 19 .venv/bin/python scripts/train_detector.py --data data/mixed --out runs/pillar_3k_h32_s0 \
#     --variants with --threads 1 --iters 3000 --seed 0 --config '{"vis_occlusion_weight": 0, "head_channels": 32}' \
#     --export models/detector_mixed_3k_h32.pt
set -e
OMP_NUM_THREADS=1 nice -n 3 .venv/bin/python scripts/evaluate_detector_scenarios.py --threads 1 \
    --model "Pillars + Visibility, 3000 steps, head 32=models/detector_mixed_3k_h32.pt" \
    --model "Pillars + Visibility, 3000 steps=models/detector_mixed_3k_w0.pt" \
    --out results/detector/mixed_3k_h32 "$@"
