#!/usr/bin/env python
"""Train PPO planners on a simvis env (``simvis train-ppo``): a thin front-end over :mod:`agents.commands.train_ppo`;
``--help`` lists the options. Ctrl-C saves a checkpoint and prints "interrupted at step N; rerun with --resume".
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

if __name__ == "__main__":
    from simvis.outputs import run_main

    # a Ctrl-C before training starts (in the imports, or numba loading its cache) is one line too
    run_main("agents.commands.train_ppo:main", "train_ppo.py",
             interrupt_message="interrupted before training started; rerun with --resume")
