"""``python -m agents.study [options]``: one part of the study (agents.study.cli); ``python -m agents.study bench
...``: the benchmark of a user's own planner (agents.study.bench)."""

import sys

if len(sys.argv) > 1 and sys.argv[1] == "bench":
    from agents.study.bench import main as bench_main

    sys.exit(bench_main(sys.argv[2:]))

from agents.study.cli import main  # noqa: E402

main()
