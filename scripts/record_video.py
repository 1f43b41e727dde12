#!/usr/bin/env python
"""Record one episode of a simvis env to a GIF or MP4 (``simvis record-video``): a thin front-end over
:mod:`agents.commands.record_video`; ``--help`` lists the options."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

if __name__ == "__main__":
    from simvis.outputs import run_main

    run_main("agents.commands.record_video:main", "record_video.py")
