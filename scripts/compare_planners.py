#!/usr/bin/env python
"""Does knowing what is occluded make a planner safer? The simvis planner study (docs/study.md; ``simvis study``).

    python scripts/compare_planners.py --quick                 # make demo: minutes on 2 cores, tiny sizes
    python scripts/compare_planners.py --episodes 600 --planners idm-mobil,idm-creep,visibility-rule \\
        --perceptions oracle,occluded,calibrated --out runs/study/part-a
    python scripts/compare_planners.py --planners '' --add-to A B --out results/study    # merge parts

Without --out a new runs/study/<UTC time> is written; a non-empty --out is refused unless --add-to names it or
--force; Ctrl-C keeps the finished episodes and --resume continues. A thin front-end over
:func:`agents.study.cli.main`; ``--help`` lists every option with its default.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

if __name__ == "__main__":
    from simvis.outputs import run_main

    # a Ctrl-C before the first episode (in the imports, or numba loading its cache) is one line too
    run_main("agents.study.cli:main", "compare_planners.py",
             interrupt_message="interrupted before any episode finished; rerun the same command")
