#!/usr/bin/env python
"""Rebuild every study summary (results/study/summary.*, its parts and side parts) from the committed episodes and
part metadata alone; ``--check`` lists the committed summaries that differ from what the code computes.

    python scripts/rebuild_summaries.py                 # rewrite summary.json / summary.md everywhere
    python scripts/rebuild_summaries.py --check         # exit 1 if any committed summary is stale
    python scripts/rebuild_summaries.py results/study/side/intersection-attn-best --plots

A thin front-end over :func:`agents.study.rebuild.main`.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.study.rebuild import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
