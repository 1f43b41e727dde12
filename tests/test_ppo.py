"""PPO trains a few hundred steps in subprocess envs, saves beside its config, reloads, resumes; the study runs it."""

import json

import numpy as np
import pytest

from agents import study
from agents.ppo import PPOPolicy, check_train_seed, latest_checkpoint, train

ENV = "simvis/merge-v0"
SMALL = {"n_steps": 64, "batch_size": 32, "n_epochs": 1, "net_arch": [16, 16]}


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("ppo") / "run"
    cfg = train(ENV, "on", "occluded", seed=3, steps=128, run_dir=d, n_envs=2, checkpoint_every=64, ppo=SMALL,
                progress=False, subprocess=True)
    assert cfg["trained_steps"] == 128
    return d


def test_train_saves_model_beside_its_config(run_dir):
    cfg = json.loads((run_dir / "config.json").read_text())
    assert cfg["env_id"] == ENV and cfg["seed"] == 3 and cfg["visibility"] == "on"
    assert cfg["env_config"]["visibility_feature"] is True and cfg["env_config"]["perception"] == "occluded"
    assert cfg["ppo"]["n_steps"] == 64 and cfg["n_envs"] == 2
    assert (run_dir / "model.zip").exists()
    assert latest_checkpoint(run_dir)[1] == 128
    assert list((run_dir / "tb").rglob("events.out.tfevents.*")), "no TensorBoard log"
    assert not list(run_dir.rglob(".*.tmp*")), "a temporary file was left behind"


def test_reload_predicts_in_the_action_space(run_dir):
    pol = PPOPolicy(run_dir)
    env = study.make_env_for(ENV, "on", "occluded")
    obs, _ = env.reset(seed=0)
    a = pol(obs)
    assert env.action_space.contains(a)
    # deterministic: the same observation gives the same action
    assert all(pol(obs) == a for _ in range(3))


def test_resume_continues_from_the_newest_checkpoint(run_dir):
    before = PPOPolicy(run_dir).model.policy.state_dict()
    cfg = train(ENV, "on", "occluded", seed=3, steps=256, run_dir=run_dir, n_envs=2, resume=True,
                checkpoint_every=64, ppo=SMALL, progress=False, subprocess=False)
    assert cfg["trained_steps"] == 256 and cfg["last_session"]["steps"] == 128
    assert latest_checkpoint(run_dir)[1] == 256
    after = PPOPolicy(run_dir).model.policy.state_dict()
    assert any(not np.allclose(before[k].numpy(), after[k].numpy()) for k in before), "resume did not train"
    with pytest.raises(ValueError, match="visibility differs"):
        train(ENV, "off", "occluded", seed=3, steps=320, run_dir=run_dir, n_envs=1, resume=True, ppo=SMALL,
              progress=False, subprocess=False)


def test_ppo_arm_in_the_study(run_dir):
    arm = study.Arm(ENV, "ppo", "on", "occluded", (str(run_dir),))
    rows = study.run_jobs(study.make_jobs([arm], 1, 1), backend="serial", progress=False)
    assert len(rows) == 1 and rows[0]["arm"] == "ppo|vis=on|occluded" and rows[0]["steps"] >= 1
    wrong = study.Arm(ENV, "ppo", "off", "occluded", (str(run_dir),))
    with pytest.raises(ValueError, match="trained with visibility"):
        study.run_jobs(study.make_jobs([wrong], 1, 1), backend="serial", progress=False)


def test_bad_arguments():
    with pytest.raises(ValueError, match="training seed"):
        check_train_seed(5000)
    with pytest.raises(ValueError, match="visibility must be"):
        train(ENV, "maybe", "occluded", seed=0, steps=10, run_dir="/tmp/never", progress=False)
