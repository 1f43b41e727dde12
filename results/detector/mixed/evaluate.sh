#!/bin/bash
# the evaluation of results/detector/mixed (metrics.json, summary.md); run from the repository root
set -e
OMP_NUM_THREADS=1 nice -n 12 .venv/bin/python scripts/evaluate_detector_scenarios.py --threads 1 --force \
    --model "Pillars + Visibility=models/detector_mixed.pt" \
    --model "Pillars + Visibility, seed 1=models/detector_mixed_seed1.pt" \
    --model "Pillars=models/detector_mixed_no_head.pt" \
    --model "Pillars, seed 1=models/detector_mixed_no_head_seed1.pt" \
    --model "Pillars + Visibility, highway only (models/detector.pt)=simvis/data/detector.pt" \
    --model "Pillars + Visibility, occlusion-weighted (w 4)=models/detector_mixed_w4.pt"
