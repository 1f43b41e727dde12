#!/bin/bash
# the mixed dataset of results/detector/mixed (issue 10 item 3); run from the repository root
set -e
M="nice -n 12 .venv/bin/python scripts/make_lidar_dataset.py --out data/mixed --workers 1 --frames 30"
$M --envs simvis/highway-fast-v0 --densities 2 3 --train-seeds 6 --val-seeds 2 --test-seeds 3
$M --envs simvis/highway-fast-v0 --densities 3 --parked-truck-spacing 25 --train-seeds 8 --val-seeds 2 --test-seeds 3
$M --envs simvis/merge-v0 --train-seeds 15 --val-seeds 4 --test-seeds 6
$M --envs simvis/intersection-fast-v0 --train-seeds 35 --val-seeds 10 --test-seeds 20
$M --envs simvis/cutout-v0 --frame-interval 0.6 --train-seeds 25 --val-seeds 6 --test-seeds 10
$M --envs simvis/occluded-merge-v0 --frame-interval 0.6 --train-seeds 20 --val-seeds 6 --test-seeds 10
$M --envs simvis/left-turn-v0 --frame-interval 0.6 --train-seeds 30 --val-seeds 8 --test-seeds 16
