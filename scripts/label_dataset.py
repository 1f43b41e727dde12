#!/usr/bin/env python
"""Visibility labels for a real dataset (``simvis label``): a thin front-end over :mod:`agents.commands.label`.

    python scripts/label_dataset.py --format kitti --root /data/kitti --out results/kitti_visibility.csv
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

if __name__ == "__main__":
    from simvis.outputs import run_main

    # a Ctrl-C before the first frame (in the imports, or numba loading its cache) is one line too
    run_main("agents.commands.label:main", "label_dataset.py",
             interrupt_message="interrupted before the first frame; rerun to resume")
