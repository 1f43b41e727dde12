"""The mains of simvis's command lines: ``simvis <command>`` (:mod:`agents.cli`) and the thin ``scripts/*.py``.

One module per command, each with ``parser()`` and ``main(argv) -> exit code``: :mod:`.demo`, :mod:`.label`,
:mod:`.record_video`, :mod:`.train_ppo`, :mod:`.ppo_behaviour`. The study's is :mod:`agents.study.cli`.
"""
