"""A run's best model: ``best.zip`` is the model of the curve's best evaluation; it survives resume and publishing,
and the study can evaluate it instead of the final model."""

import json
import logging
import shutil

import numpy as np
import pytest
import torch
from test_ppo import SMALL  # the tiny merge-v0 run of tests/test_ppo.py

from agents.ppo import (
    BEST_MODEL,
    PPOConfig,
    PPOPolicy,
    PPORun,
    best_model_step,
    best_row,
    copy_run,
    read_curve,
)
from agents.ppo import run as run_module
from agents.ppo.run import saved_steps


def script_returns(monkeypatch, returns):
    """Each evaluation is a real episode whose mean return is replaced by the next of ``returns``, so which
    evaluation is best is known in advance."""
    real, it = run_module.evaluate, iter(returns)
    monkeypatch.setattr(run_module, "evaluate", lambda *a, **k: {**real(*a, **k), "mean_return": next(it)})


def params(path):
    from stable_baselines3 import PPO

    return PPO.load(path, device="cpu").policy.state_dict()


def same_params(a, b) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_best_row_is_the_highest_return_earliest_of_equals():
    rows = [{"step": s, "mean_return": r} for s, r in [(0, -1.0), (64, 0.5), (128, 0.2), (192, 0.5)]]
    assert best_row(rows)["step"] == 64
    assert best_row(rows[:1])["step"] == 0 and best_row([]) is None


def test_best_zip_is_the_model_of_the_best_evaluation_and_moves_on_with_training(tmp_path, monkeypatch):
    d = tmp_path / "run"
    script_returns(monkeypatch, [0.1, 0.5, 0.3, 0.7])
    run = PPORun.train(PPOConfig(**SMALL, steps=128, n_envs=1), d, progress=False)
    assert [(r["step"], r["mean_return"]) for r in read_curve(d / "curve.csv")] == [(0, 0.1), (64, 0.5), (128, 0.3)]
    assert saved_steps(d / BEST_MODEL) == 64 == best_model_step(d)
    assert same_params(params(d / BEST_MODEL), params(d / "checkpoints" / "ppo_64.zip"))
    assert not same_params(params(d / BEST_MODEL), run.model.policy.state_dict())
    best = PPORun.load(d, best=True)
    assert best.trained_steps == 64 and PPORun.load(d).trained_steps == 128
    obs = np.random.default_rng(0).normal(size=best.model.observation_space.shape).astype(np.float32)
    want = int(PPORun.load(d, checkpoint=d / "checkpoints" / "ppo_64.zip").model.predict(obs, deterministic=True)[0])
    assert int(best.model.predict(obs, deterministic=True)[0]) == want
    assert PPOPolicy(d, best=True).model.num_timesteps == 64

    run = PPORun.train(PPOConfig(**SMALL, steps=192, n_envs=1), d, resume=True, progress=False)
    assert run.trained_steps == 192 and best_model_step(d) == 192  # 0.7 beats 0.5: the final model is the best
    assert same_params(params(d / BEST_MODEL), params(d / "model.zip"))


def test_a_best_zip_whose_evaluation_the_resume_drops_is_replaced(tmp_path, monkeypatch, caplog):
    """A run killed hard after its evaluation at 128 but before that step's model was kept: the resume goes back
    to the checkpoint at 64, drops the row at 128 and with it the best.zip it made; the checkpoint, now the best
    evaluation, becomes best.zip."""
    d = tmp_path / "run"
    script_returns(monkeypatch, [0.1, 0.5, 0.9, 0.3])
    PPORun.train(PPOConfig(**SMALL, steps=128, n_envs=1), d, progress=False)
    assert best_model_step(d) == 128
    (d / "model.zip").unlink()
    (d / "checkpoints" / "ppo_128.zip").unlink()
    with caplog.at_level(logging.WARNING, logger="simvis"):  # the library logs, it never prints
        PPORun.train(PPOConfig(**SMALL, steps=128, n_envs=1), d, resume=True, progress=False)
    assert "was dropped with the rows after the checkpoint; removed" in caplog.text
    assert all(r.name.startswith("simvis.") for r in caplog.records)
    assert [(r["step"], r["mean_return"]) for r in read_curve(d / "curve.csv")] == [(0, 0.1), (64, 0.5), (128, 0.3)]
    assert best_model_step(d) == 64
    assert same_params(params(d / BEST_MODEL), params(d / "checkpoints" / "ppo_64.zip"))


def test_a_best_zip_that_is_not_the_curves_best_is_refused(tmp_path, monkeypatch):
    d = tmp_path / "run"
    script_returns(monkeypatch, [0.1, 0.5, 0.3])
    PPORun.train(PPOConfig(**SMALL, steps=128, n_envs=1), d, progress=False)
    shutil.copy(d / "model.zip", d / BEST_MODEL)  # step 128, but the curve's best is 64
    with pytest.raises(ValueError, match=r"best.zip: a model of step 128, but the best evaluation of .*curve.csv "
                                         r"is at step 64"):
        PPORun.load(d, best=True)
    (d / BEST_MODEL).unlink()
    with pytest.raises(ValueError, match="best.zip: no such model"):
        PPOPolicy(d, best=True)


def test_publishing_keeps_best_zip_only_where_it_belongs_to_the_published_curve(tmp_path, monkeypatch):
    d = tmp_path / "run"
    script_returns(monkeypatch, [0.1, 0.5, 0.3])
    PPORun.train(PPOConfig(**SMALL, steps=128, n_envs=1), d, progress=False)
    assert copy_run(d, tmp_path / "pub") == 128 and best_model_step(tmp_path / "pub") == 64
    # the published best model is its evaluation copy: the same policy, no optimiser state, a third of the size
    pub, orig = tmp_path / "pub" / BEST_MODEL, d / BEST_MODEL
    assert same_params(params(pub), params(orig)) and pub.stat().st_size < 0.6 * orig.stat().st_size
    # a run published before runs kept a best model gets it on the next copy, though its step did not move
    from agents.ppo import copy_finished

    shutil.copytree(d, tmp_path / "src" / "run")
    shutil.copytree(tmp_path / "pub", tmp_path / "dst" / "run")
    (tmp_path / "dst" / "run" / BEST_MODEL).unlink()
    assert [r["action"] for r in copy_finished(tmp_path / "src", tmp_path / "dst")] == ["copied: best.zip"]
    assert best_model_step(tmp_path / "dst" / "run") == 64
    assert [r["action"] for r in copy_finished(tmp_path / "src", tmp_path / "dst")] == ["unchanged"]

    # mid-session: the evaluation at 192 is the new best, but the published run ends at model.zip's 128
    cfg = json.loads((d / "config.json").read_text())
    rows = read_curve(d / "curve.csv") + [{**read_curve(d / "curve.csv")[-1], "step": 192, "mean_return": 2.0}]
    from agents.ppo.curve import write_curve

    write_curve(d / "curve.csv", rows)
    shutil.copy(d / "checkpoints" / "ppo_128.zip", d / BEST_MODEL)  # stands in for the 192 model's file
    (d / "config.json").write_text(json.dumps({**cfg, "trained_steps": 192}))
    assert copy_run(d, tmp_path / "pub2") == 128
    assert not (tmp_path / "pub2" / BEST_MODEL).exists()


def test_an_evaluation_copy_acts_like_the_model_and_keeps_only_the_optimiser_settings(tmp_path, monkeypatch):
    import io
    import zipfile

    from stable_baselines3 import PPO

    from agents.ppo.publish import OPTIMIZER_MEMBER, evaluation_copy

    d = tmp_path / "run"
    script_returns(monkeypatch, [0.1, 0.5, 0.3])
    PPORun.train(PPOConfig(**SMALL, steps=128, n_envs=1), d, progress=False)
    orig = (d / "model.zip").read_bytes()
    (tmp_path / "copy.zip").write_bytes(evaluation_copy(orig))
    a, b = PPO.load(d / "model.zip", device="cpu"), PPO.load(tmp_path / "copy.zip", device="cpu")
    assert same_params(a.policy.state_dict(), b.policy.state_dict())
    obs = np.stack([a.observation_space.sample() for _ in range(16)])
    assert np.array_equal(a.predict(obs, deterministic=True)[0], b.predict(obs, deterministic=True)[0])
    assert a.policy.optimizer.state_dict()["state"] and not b.policy.optimizer.state_dict()["state"]
    assert b.policy.optimizer.param_groups[0]["lr"] == a.policy.optimizer.param_groups[0]["lr"]
    with zipfile.ZipFile(io.BytesIO(orig)) as z1, zipfile.ZipFile(tmp_path / "copy.zip") as z2:  # the rest as it was
        assert z1.namelist() == z2.namelist()
        assert all(z1.read(n) == z2.read(n) for n in z1.namelist() if n != OPTIMIZER_MEMBER)
    with pytest.raises(ValueError, match=r"^m.zip: not an SB3 model file"):
        evaluation_copy(b"not a zip", name="m.zip")
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("policy.pth", b"")
    with pytest.raises(ValueError, match=r"^m.zip: no policy.optimizer.pth member \(members: policy.pth\)"):
        evaluation_copy(buf.getvalue(), name="m.zip")
