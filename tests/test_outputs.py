"""Results are never lost or overwritten (issue 29, item 1): simvis.outputs and the study's use of it.

Fast tests run the study's CLI in-process at 1-3 episodes; the subprocess Ctrl-C and kill -9 cases are ``slow``.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from agents.study import backends, cli, runner
from simvis import outputs

REPO = Path(__file__).resolve().parents[1]
TINY = ["--scenarios", "simvis/merge-v0", "--perceptions", "oracle", "--planners", "idm-mobil",
        "--column-controls", "", "--backend", "serial", "--workers", "1", "--no-progress"]


def test_the_default_out_is_never_a_committed_results_folder():
    for argv in (["--episodes", "1"], ["--quick"], ["--full"]):
        out = Path(cli.config_from_args(argv).out)
        assert out.parts[:2] == ("runs", "study") and len(out.parts) == 3, out  # runs/ is gitignored
    assert "runs/" in (REPO / ".gitignore").read_text().splitlines()
    a, b = outputs.timestamped("runs/study"), outputs.timestamped("runs/study")
    assert a.parent == b.parent == Path("runs/study")


def _no_work(monkeypatch):
    def fail(*a, **k):
        raise AssertionError("work started before the output was checked")

    monkeypatch.setattr(runner, "build_arms", fail)


def test_a_non_empty_out_is_refused_in_one_line_before_work(tmp_path, monkeypatch, capsys):
    out = tmp_path / "study"
    out.mkdir()
    (out / "episodes.csv").write_text("19,701 lines of someone's study\n")
    _no_work(monkeypatch)
    with pytest.raises(SystemExit) as e:
        cli.main(["--episodes", "1", *TINY, "--out", str(out)])
    msg = str(e.value)
    assert "\n" not in msg and f"--add-to {out}" in msg and "--force" in msg and "not empty" in msg
    assert (out / "episodes.csv").read_text() == "19,701 lines of someone's study\n"


@pytest.mark.parametrize("kind", ["proc", "file", "under-a-file"])
def test_an_unwritable_out_fails_in_one_line_before_any_episode(kind, tmp_path, monkeypatch):
    f = tmp_path / "a-file.txt"
    f.write_text("x")
    out = {"proc": Path("/proc/simvis-x"), "file": f, "under-a-file": f / "sub"}[kind]
    _no_work(monkeypatch)
    with pytest.raises(SystemExit) as e:
        cli.main(["--episodes", "1", *TINY, "--out", str(out)])
    msg = str(e.value)
    assert msg.startswith(f"compare_planners.py: {out}") and "\n" not in msg, msg
    assert f.read_text() == "x"


def test_stale_tmp_files_are_removed_and_do_not_count_as_content(tmp_path):
    (tmp_path / ".episodes.csv.abc.tmp").write_text("half")
    assert outputs.is_empty_dir(tmp_path)
    assert outputs.clean_stale_tmp(tmp_path) == [tmp_path / ".episodes.csv.abc.tmp"]
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "new.tmp").write_text("a write in progress")
    assert outputs.clean_stale_tmp(tmp_path, older_than_s=3600) == [] and (tmp_path / "new.tmp").exists()


def test_a_run_script_alone_does_not_make_a_folder_non_empty(tmp_path):
    """A results folder holds its own ``evaluate.sh`` / ``train.sh`` before the run: that is no result to protect,
    so no ``--force`` is needed; a result beside it is refused, and named."""
    (tmp_path / "train.sh").write_text("#!/bin/bash\n")
    assert outputs.is_empty_dir(tmp_path)
    outputs.refuse_non_empty(tmp_path, allowed=False, hint="pass --force")
    (tmp_path / "metrics.json").write_text("{}")
    assert not outputs.is_empty_dir(tmp_path)
    with pytest.raises(outputs.OutputError, match=r"\(1 file\(s\), e\.g\. metrics\.json\)"):
        outputs.refuse_non_empty(tmp_path, allowed=False, hint="pass --force")


def test_the_journal_keeps_whole_chunks_and_drops_a_torn_last_one(tmp_path):
    j = tmp_path / "j.jsonl"
    outputs.append_chunk(j, [{"seed": 1, "x": float("nan")}, {"seed": 2, "x": None}])
    outputs.append_chunk(j, [{"seed": 3, "x": 1.5}])
    with open(j, "ab") as f:  # a crash in the middle of the third append
        f.write(b'{"rows": [{"seed": 4, "x"')
    rows = outputs.read_chunks(j)
    assert [r["seed"] for r in rows] == [1, 2, 3] and rows[0]["x"] != rows[0]["x"] and rows[1]["x"] is None
    j.write_bytes(b'garbage\n{"rows": []}\n')  # damage before the last line is not a torn append: say where
    with pytest.raises(outputs.OutputError, match=r"j.jsonl:1: not a chunk"):
        outputs.read_chunks(j)


def test_interrupted_finds_ctrl_c_under_a_numba_systemerror_and_run_main_says_one_line(capsys):
    def numba_cache_load():
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt:
            raise SystemError("_numba_unpickle returned a result with an exception set") from None

    def chained():
        try:
            numba_cache_load()
        except SystemError as e:
            raise RuntimeError("while loading") from e

    for fn in (numba_cache_load, chained):
        with pytest.raises(SystemExit) as e:
            outputs.run_main(fn, "prog", interrupt_message=lambda: "interrupted at frame 7; rerun to resume")
        assert e.value.code == 130
        assert capsys.readouterr().err == "interrupted at frame 7; rerun to resume\n"
    with pytest.raises(SystemExit) as e:
        outputs.run_main(lambda: (_ for _ in ()).throw(ValueError("bad value\nmore")), "prog")
    assert e.value.code == 2 and capsys.readouterr().err == "prog: bad value\n"
    with pytest.raises(ZeroDivisionError):  # a bug is not hidden
        outputs.run_main(lambda: 1 / 0, "prog")


def test_run_jobs_hands_over_each_finished_job_and_stops_on_ctrl_c(monkeypatch):
    """The fast twin of the next test: on_rows gets each job's rows as it finishes; Ctrl-C in the third job
    propagates as KeyboardInterrupt after the first two were handed over (the process pool: the slow tests)."""
    backend = "serial"
    jobs = [{"arm": {}, "seeds": [s], "train_index": 0, "run": None} for s in range(3)]
    got = []

    def fake(job):
        if job["seeds"] == [2]:
            raise KeyboardInterrupt
        return [{"seed": job["seeds"][0]}]

    monkeypatch.setattr(backends, "run_job", fake)
    with pytest.raises(KeyboardInterrupt):
        backends.run_jobs(jobs, backend=backend, progress=False, on_rows=lambda i, rows: got.append((i, rows)))
    assert got == [(0, [{"seed": 0}]), (1, [{"seed": 1}])]
    jobs[2]["seeds"] = [7]
    assert backends.run_jobs(jobs, backend=backend, progress=False) == [{"seed": 0}, {"seed": 1}, {"seed": 7}]


@pytest.mark.slow
def test_ctrl_c_keeps_finished_episodes_and_resume_runs_only_the_rest(tmp_path, monkeypatch, capsys):
    """Ctrl-C after 2 of 3 episodes: one line, the 2 in the journal; a plain rerun is refused; --resume runs only
    the third, says so, and episodes.csv then holds the 3 in seed order with the 2 kept exactly.

    Slow (real episodes, about 5-20 s); the fast twin is the test above."""
    out = tmp_path / "s"
    argv = ["--episodes", "3", "--chunk", "1", *TINY, "--out", str(out)]
    real, calls = backends.run_job, []

    def interrupt_third(job):
        calls.append(job["seeds"])
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(job)

    monkeypatch.setattr(backends, "run_job", interrupt_third)
    with pytest.raises(SystemExit) as e:
        cli.main(argv)
    assert e.value.code == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"interrupted: 2 of 3 episodes kept in {out / runner.JOURNAL}; rerun with --resume --out {out}"]
    kept = outputs.read_chunks(out / runner.JOURNAL)
    assert [r["eval_seed"] for r in kept] == [10_000_000, 10_000_001] and not (out / "episodes.csv").exists()
    with pytest.raises(SystemExit, match="holds an interrupted run .*pass --resume"):
        cli.main(argv)
    monkeypatch.setattr(backends, "run_job", lambda job: calls.append(job["seeds"]) or real(job))
    calls.clear()
    cli.main([*argv, "--resume"])
    assert calls == [[10_000_002]]
    assert f"resuming: 2 of 3 episodes already in {out}" in capsys.readouterr().out
    from agents.study import read_episodes

    rows, _ = read_episodes(out / "episodes.csv")
    assert [r["eval_seed"] for r in rows] == [10_000_000, 10_000_001, 10_000_002]
    for got, want in zip(rows, kept):
        assert got["outcome"] == want["outcome"] and got["steps"] == want["steps"]
    assert not (out / runner.JOURNAL).exists()  # episodes.csv holds them all now
    summary = json.loads((out / "summary.json").read_text())
    assert summary["arms"][0]["n"] == 3


def test_a_journal_of_other_options_is_refused_on_resume(tmp_path):
    job = {"arm": {"scenario": "simvis/merge-v0", "planner": "idm-mobil", "visibility": "off",
                   "perception": "oracle"}, "train_index": 0, "run": None, "seeds": [5, 6]}
    arm_name = runner.Arm.from_dict(job["arm"]).name
    left, done = runner.resume_jobs([job], [{"scenario": "simvis/merge-v0", "arm": arm_name, "train_index": 0,
                                            "eval_seed": 5}], tmp_path)
    assert [j["seeds"] for j in left] == [[6]] and list(done) == [("simvis/merge-v0", arm_name, 0, 5)]
    with pytest.raises(outputs.OutputError, match="belong to no arm of this run.*seed 9"):
        runner.resume_jobs([job], [{"scenario": "simvis/merge-v0", "arm": arm_name, "train_index": 0,
                                    "eval_seed": 9}], tmp_path)


def test_resume_needs_the_out_and_excludes_force(capsys):
    for argv, msg in ((["--resume"], "pass the --out of the interrupted run"),
                      (["--resume", "--force", "--out", "x"], "pass one")):
        with pytest.raises(SystemExit):
            cli.config_from_args(["--episodes", "1", *argv])
        assert msg in capsys.readouterr().err


def test_a_json_object_flag_is_one_line_naming_the_flag(capsys):
    """``outputs.json_object``: the study's --scenario-config and record-video's --config say the same two lines."""
    bad = {"[1]": "expected a JSON object of scenario id -> env config, got '[1]'",
           "{bad": "not JSON (Expecting property name enclosed in double quotes at column 2): '{bad'"}
    for text, msg in bad.items():
        with pytest.raises(SystemExit):
            cli.config_from_args(["--episodes", "1", "--scenario-config", text])
        assert capsys.readouterr().err.strip().splitlines()[-1].endswith(f"--scenario-config: {msg}")
    assert cli.config_from_args(["--episodes", "1", "--scenario-config", '{"simvis/merge-v0": {"duration": 9}}'])
    with pytest.raises(outputs.argparse.ArgumentTypeError, match=r"^--config: expected a JSON object of keys, got '3'$"):
        outputs.json_object("--config")("3")


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return False
    return state not in ("Z", "X")


def test_a_worker_exits_when_its_parent_is_killed():
    """exit_with_parent in a forked child; the parent is SIGKILLed; the child is gone within seconds."""
    code = ("import os, sys, time\n"
            "from simvis.outputs import exit_with_parent\n"
            "pid = os.fork()\n"
            "if pid == 0:\n"
            "    exit_with_parent(poll_s=0.1)\n"
            "    print(os.getpid(), flush=True)\n"
            "    time.sleep(60)\n"
            "    os._exit(0)\n"
            "time.sleep(60)\n")
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, cwd=REPO)
    child = int(p.stdout.readline())
    assert _alive(child)
    p.kill()
    p.wait()
    t0 = time.time()
    while _alive(child) and time.time() - t0 < 10:
        time.sleep(0.05)
    assert not _alive(child)


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if int((d / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    out.append(int(d.name))
            except (OSError, IndexError, ValueError):
                pass
    return out


@pytest.mark.slow
def test_kill_9_on_the_study_leaves_no_worker_or_resource_tracker_behind(tmp_path):
    """The process backend with 2 workers busy; kill -9 on the parent: workers and resource tracker all exit."""
    cmd = [sys.executable, str(REPO / "scripts/compare_planners.py"), "--episodes", "40", "--chunk", "20",
           *TINY[:-5], "--backend", "process", "--workers", "2", "--no-progress", "--out", str(tmp_path / "s")]
    p = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t0 = time.time()
    kids: list[int] = []
    while time.time() - t0 < 120 and len(kids) < 3:  # 2 workers + the resource tracker
        kids = _children(p.pid)
        time.sleep(0.5)
    assert len(kids) >= 3, kids
    time.sleep(3)  # the workers are inside their episodes
    p.kill()
    p.wait()
    t0 = time.time()
    # a worker still importing (tens of seconds at load 10 on 2 cores) exits as soon as its initializer runs
    while any(_alive(k) for k in kids) and time.time() - t0 < 180:
        time.sleep(0.2)
    assert not [k for k in kids if _alive(k)]


@pytest.mark.slow
def test_ctrl_c_on_compare_planners_is_one_line_and_resume_finishes(tmp_path):
    """SIGINT to scripts/compare_planners.py (process backend) once an episode is in the journal: exit 130, the
    one line, no traceback; --resume then finishes with the kept episodes."""
    out = tmp_path / "s"
    cmd = [sys.executable, str(REPO / "scripts/compare_planners.py"), "--episodes", "6", "--chunk", "1",
           *TINY[:-5], "--backend", "process", "--workers", "2", "--no-progress", "--out", str(out)]
    p = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.time()
    while not outputs.read_chunks(out / runner.JOURNAL) and time.time() - t0 < 120 and p.poll() is None:
        time.sleep(0.1)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130 and "Traceback" not in err, err
    kept = len(outputs.read_chunks(out / runner.JOURNAL))
    assert err.strip().splitlines() == [f"interrupted: {kept} of 6 episodes kept in {out / runner.JOURNAL}; "
                                        f"rerun with --resume --out {out}"]
    res = subprocess.run([*cmd, "--resume"], cwd=REPO, capture_output=True, text=True, timeout=300,
                         env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert res.returncode == 0, res.stderr
    assert f"resuming: {kept} of 6 episodes already in {out}" in res.stdout
    assert sum(1 for _ in open(out / "episodes.csv")) == 7


def test_ppo_training_stopped_by_a_ctrl_c_that_numba_wrapped_saves_and_names_the_step(tmp_path):
    """The failure of test_ppo_grid's slow Ctrl-C test: SIGINT while numba loads its cache surfaces as
    ``SystemError: _numba_unpickle returned a result with an exception set``; training still stops with its
    checkpoint and the one line (here raised from a callback at step 32, as numba would inside an env step)."""
    from stable_baselines3.common.callbacks import BaseCallback

    from agents.ppo import PPOConfig, PPORun, TrainingInterrupted, latest_checkpoint

    class NumbaCtrlC(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps >= 32:
                try:
                    raise KeyboardInterrupt
                except KeyboardInterrupt:
                    raise SystemError("_numba_unpickle returned a result with an exception set") from None
            return True

    cfg = PPOConfig(env_id="simvis/merge-v0", n_steps=32, batch_size=32, n_epochs=1, net_arch=(8,), steps=128,
                    n_envs=1, vec_backend="dummy", checkpoint_every=64, eval_every=0)
    with pytest.raises(TrainingInterrupted, match=r"^interrupted at step 32; rerun with --resume$"):
        PPORun.train(cfg, tmp_path / "run", progress=False, callbacks=[NumbaCtrlC()])
    assert latest_checkpoint(tmp_path / "run")[1] == 32


@pytest.mark.parametrize("script, extra", [
    ("bench_lidar", []), ("bench_detector", []), ("bench_scenarios", []), ("bench_warm_start", []),
    ("calibrate_perception", []), ("evaluate_detector", []), ("evaluate_detector_scenarios", []),
    ("evaluate_ppo", ["--runs", "x"]), ("make_lidar_dataset", []), ("train_detector", []),
])
def test_every_script_that_writes_checks_its_output_before_work(script, extra, capsys):
    """--out under /proc (which cannot hold a folder): argparse's one line, exit 2, before any work."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(f"script_{script}", REPO / "scripts" / f"{script}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    with pytest.raises(SystemExit) as e:
        module.main(["--out", "/proc/simvis-x/out.json", *extra])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "/proc/simvis-x" in err.splitlines()[-1] and "cannot create" in err


def test_a_binary_episodes_csv_or_summary_to_merge_is_named(tmp_path, capsys):
    from agents.study import read_episodes
    from agents.study.output import read_summary

    (tmp_path / "episodes.csv").write_bytes(b"\x89PNG\r\n\x1a\n\x00")
    with pytest.raises(ValueError, match=r"episodes.csv: not a text file \(episodes.csv\): byte 0x89 at offset 0"):
        read_episodes(tmp_path / "episodes.csv")
    (tmp_path / "summary.json").write_bytes(b"\xff\xfe{}")
    with pytest.raises(ValueError, match=r"summary.json: not a text file"):
        read_summary(tmp_path)
    out = tmp_path / "new"
    with pytest.raises(SystemExit, match=r"compare_planners.py: .*episodes.csv: not a text file"):
        cli.main(["--episodes", "1", *TINY[:6], "--planners", "", "--add-to", str(tmp_path), "--out", str(out)])
