#!/usr/bin/env python
"""`make demo` (``simvis demo``): a thin front-end over :mod:`agents.commands.demo`; ``--help`` lists the options."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

if __name__ == "__main__":
    from simvis.outputs import run_main

    run_main("agents.commands.demo:main", "demo.py")
