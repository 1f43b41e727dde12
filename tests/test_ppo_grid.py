"""A grid of PPO runs: configs from arms x seeds, trained serially and as Ray jobs at tiny size; the CLI's Ctrl-C."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from agents.ppo import PPOConfig, PPORun, grid_configs, latest_checkpoint, read_curve, train_grid

TINY = PPOConfig(env_id="simvis/intersection-fast-v0", steps=32, n_steps=32, batch_size=32, n_epochs=1,
                 net_arch=(8,), eval_every=32, eval_episodes=1, checkpoint_every=32)
ARMS = [("off", "oracle"), ("on", "calibrated")]


def test_grid_configs_and_bad_grids(tmp_path):
    cfgs = grid_configs(TINY, ARMS, [0, 1])
    assert [(c.visibility, c.perception, c.seed) for c in cfgs] == [
        ("off", "oracle", 0), ("off", "oracle", 1), ("on", "calibrated", 0), ("on", "calibrated", 1)]
    assert all(c.steps == 32 and c.net_arch == (8,) for c in cfgs)
    with pytest.raises(ValueError, match=f"empty grid: no runs to train under {tmp_path}"):
        train_grid([], tmp_path)
    with pytest.raises(ValueError, match="share a directory name"):
        train_grid([TINY, TINY], tmp_path)
    with pytest.raises(ValueError, match="backend must be one of"):
        train_grid(cfgs, tmp_path, backend="slurm")


def _check_grid(cfgs, rows, root):
    assert [r["name"] for r in rows] == [c.name for c in cfgs]
    for cfg, row in zip(cfgs, rows):
        d = root / cfg.name
        assert row["trained_steps"] == 32 and Path(row["run"]) == d
        run = PPORun.load(d)
        assert run.config == cfg and run.trained_steps == 32
        assert [r["step"] for r in read_curve(d / "curve.csv")] == [0, 32]


def test_serial_grid_and_resume_at_tiny_size(tmp_path):
    cfgs = grid_configs(TINY, ARMS, [0])
    _check_grid(cfgs, train_grid(cfgs, tmp_path, backend="serial"), tmp_path)
    # resuming the same grid with a larger budget continues each run of the same grid with a larger budget continues each run
    rows = train_grid([c.replace(steps=64) for c in cfgs], tmp_path, backend="serial")
    assert [r["trained_steps"] for r in rows] == [64, 64]


@pytest.mark.slow
def test_ray_grid_at_tiny_size(tmp_path):
    """The same tiny grid as Ray jobs on a local Ray (RAY_ADDRESS unset); slow: Ray's start-up on 2 cores."""
    ray = pytest.importorskip("ray")
    cfgs = grid_configs(TINY, ARMS, [0])
    env = os.environ.pop("RAY_ADDRESS", None)
    try:
        rows = train_grid(cfgs, tmp_path, backend="ray", workers=2)
    finally:
        ray.shutdown()
        if env is not None:
            os.environ["RAY_ADDRESS"] = env
    _check_grid(cfgs, rows, tmp_path)


@pytest.mark.slow
def test_ctrl_c_on_the_command_line_says_how_to_resume(tmp_path):
    """SIGINT to scripts/train_ppo.py: one line naming the step, no traceback; --resume then finishes the run.

    Slow (two interpreter start-ups); the fast version is test_ppo.py's in-process interrupt."""
    out = tmp_path / "run"
    repo = Path(__file__).resolve().parents[1]
    cmd = [sys.executable, str(repo / "scripts/train_ppo.py"), "--env", "simvis/intersection-fast-v0",
           "--arms", "off:oracle", "--steps", "100000", "--n-steps", "32", "--batch-size", "32",
           "--checkpoint-every", "32", "--eval-every", "0", "--out", str(out), "--no-progress"]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=repo,
                         env={**os.environ, "OMP_NUM_THREADS": "1"})
    t0 = time.time()
    while latest_checkpoint(out) is None and time.time() - t0 < 120 and p.poll() is None:
        time.sleep(0.2)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert "Traceback" not in err, err
    step = latest_checkpoint(out)[1]
    assert lines[-1] == f"interrupted at step {step}; rerun with --resume"
    res = subprocess.run([*cmd[:cmd.index("100000")], str(step + 32), *cmd[cmd.index("100000") + 1:], "--resume"],
                         capture_output=True, text=True, cwd=repo, timeout=120)
    assert res.returncode == 0, res.stderr
    assert PPORun.load(out).trained_steps >= step + 32


@pytest.mark.parametrize("extra, message", [
    ("{bad", r"--env-extra: not JSON"),
    ("[1, 2]", r"PPOConfig.env_extra must be a dict of env config keys"),
])
def test_train_ppo_refuses_a_bad_env_extra_in_one_line(extra, message, tmp_path, run_script):
    # scripts/train_ppo.py in-process (conftest.run_script): its exit code and stderr as a subprocess gives them
    code, _, err = run_script("train_ppo.py", "--env", "simvis/merge-v0", "--env-extra", extra, "--root", tmp_path)
    assert code != 0 and "Traceback" not in err
    import re

    assert re.search(message, err), err
    assert not list(tmp_path.iterdir())
