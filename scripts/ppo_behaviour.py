#!/usr/bin/env python
"""What a PPO run does that its clone does not (``simvis ppo-behaviour``): a thin front-end over
:mod:`agents.commands.ppo_behaviour`; ``--help`` lists the options."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

if __name__ == "__main__":
    from simvis.outputs import run_main

    run_main("agents.commands.ppo_behaviour:main", "ppo_behaviour.py")  # a bad value or Ctrl-C: one line
