#!/usr/bin/env python
"""Does knowing what is occluded make a planner safer? The simvis planner study (docs/study.md).

    python scripts/compare_planners.py --quick                 # make demo: minutes on 2 cores, tiny sizes
    python scripts/compare_planners.py --episodes 600 --planners idm-mobil,idm-creep,visibility-rule \\
        --perceptions oracle,occluded,calibrated --out results/study
    python scripts/compare_planners.py --planners '' --add-to A B --out results/study    # merge parts

A thin front-end over :func:`agents.study.cli.main`; ``--help`` lists every option.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.study.cli import main  # noqa: E402

if __name__ == "__main__":
    main()
