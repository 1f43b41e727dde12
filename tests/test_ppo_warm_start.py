"""Warm start by behaviour cloning (agents.ppo.warm_start): seeds, the cloning itself, DAgger's rounds, the run."""

import json

import numpy as np
import pytest

from agents.ppo import EVAL_SEED_BASE, TRAIN_SEED_LIMIT, VALIDATION_SEED_BASE, PPOConfig, PPORun, read_curve
from agents.ppo.warm_start import (
    Demonstrations,
    behaviour_clone,
    collect_demonstrations,
    concatenate,
    demo_seeds,
    discounted_returns,
)

ENV = "simvis/intersection-fast-v0"
SMALL = dict(env_id=ENV, visibility="off", perception="oracle", seed=1, n_steps=16, batch_size=16, n_epochs=1,
             net_arch=(16, 16), checkpoint_every=16, eval_every=16, eval_episodes=1, env_extra={"duration": 4})


def test_demonstration_seeds_are_their_own():
    """Every training seed's block lies above every training reset and below the held-out and test seeds."""
    first, last = demo_seeds(0, 1)[0], demo_seeds(TRAIN_SEED_LIMIT - 1, 1000)[-1]
    assert first > (TRAIN_SEED_LIMIT - 1) * 1000 + 999  # the vectorised envs' first resets: seed * 1000 + rank
    assert last < VALIDATION_SEED_BASE < EVAL_SEED_BASE
    assert not set(demo_seeds(0, 1000)) & set(demo_seeds(1, 1000))
    with pytest.raises(ValueError, match="demonstration episodes must be in \\[1, 1000\\], got 1001"):
        demo_seeds(0, 1001)


def test_discounted_returns_by_hand():
    assert discounted_returns([1.0, 2.0, -4.0], 0.5).tolist() == [1.0 + 0.5 * 2.0 + 0.25 * -4.0, 2.0 - 2.0, -4.0]


class _Model:
    """The part of an SB3 model the cloning touches: a real SB3 actor-critic policy (MlpPolicy) on a box input."""

    def __init__(self, shape, n_actions):
        import gymnasium as gym
        from stable_baselines3.common.policies import ActorCriticPolicy

        self.policy = ActorCriticPolicy(gym.spaces.Box(-1, 1, shape, np.float32), gym.spaces.Discrete(n_actions),
                                        lambda _: 3e-4, net_arch=[32, 32])


def _rule_demos(n, seed):
    """Decisions of a known rule: action = which of 3 bands the first input falls in; return = 2 * second input."""
    rng = np.random.default_rng(seed)
    obs = rng.uniform(-1, 1, (n, 1, 4)).astype(np.float32)
    actions = np.digitize(obs[:, 0, 0], [-1 / 3, 1 / 3]).astype(np.int64)
    return Demonstrations(obs=obs, actions=actions, driven=actions, returns=2 * obs[:, 0, 1],
                          episode=np.arange(n) // 10, crashed=np.zeros(n // 10, bool), arrived=np.ones(n // 10, bool))


def test_behaviour_clone_learns_a_known_rule_and_holds_out_the_last_episodes():
    demos = _rule_demos(2000, 0)
    model = _Model((1, 4), 3)
    fit = behaviour_clone(model, demos, epochs=40, learning_rate=3e-3, seed=0)
    assert fit["heldout_episodes"] == 20 and fit["heldout"]["decisions"] == 200 and fit["train"]["decisions"] == 1800
    assert fit["heldout"]["accuracy"] >= 0.95, fit  # the rule is a function of the input: a clone can learn it
    assert fit["heldout"]["value_loss"] < 0.05, fit  # and the value head the returns (variance 4/3 untrained)
    confusion = np.array(fit["heldout"]["confusion"])
    assert confusion.sum() == 200 and confusion.trace() / 200 == pytest.approx(fit["heldout"]["accuracy"])
    assert confusion.sum(axis=1).tolist() == np.bincount(demos.actions[1800:], minlength=3).tolist()  # rows: planner
    fresh = behaviour_clone(_Model((1, 4), 3), demos, epochs=0)
    assert fresh["heldout"]["accuracy"] < 0.7 and fresh["heldout"]["value_loss"] > 0.5  # it is the fit that learns


def test_concatenate_renumbers_the_episodes():
    a, b = _rule_demos(20, 0), _rule_demos(30, 1)
    both = concatenate([a, b])
    assert len(both) == 50 and both.episode.tolist() == [0] * 10 + [1] * 10 + [2] * 10 + [3] * 10 + [4] * 10
    assert both.crashed.shape == (5,) and np.array_equal(both.obs[20:], b.obs)


def test_dagger_rollouts_are_driven_by_the_clone_and_labelled_by_the_planner():
    cfg = PPOConfig(**SMALL, steps=16)
    own = collect_demonstrations(cfg, "idm-mobil", [7])
    assert np.array_equal(own.actions, own.driven) and own.obs.shape[1:] == (1, 15, 7)
    slower = 0  # the intersection's meta-actions: SLOWER, IDLE, FASTER
    dagger = collect_demonstrations(cfg, "idm-mobil", [7], act=lambda obs: slower)
    assert set(dagger.driven.tolist()) == {slower}
    assert dagger.actions[0] == own.actions[0]  # the same first state, labelled by the same planner
    assert not np.array_equal(dagger.obs[-1], own.obs[-1])  # but the clone drove elsewhere


def test_a_warm_started_run_records_the_cloning_as_a_session_and_resumes_without_redoing_it(tmp_path):
    cfg = PPOConfig(**SMALL, steps=16, warm_start="idm-mobil", warm_start_episodes=2, warm_start_epochs=2,
                    warm_start_rounds=1)
    assert cfg.name == "intersection-fast-v0-off-oracle-bc-idm-mobil-s1"
    d = tmp_path / cfg.name
    PPORun.train(cfg, d, progress=False)
    raw = json.loads((d / "config.json").read_text())
    ws, ppo = raw["sessions"]
    assert ws["kind"] == "warm-start" and ws["planner"] == "idm-mobil" and ws["episodes"] == 2
    assert ws["env_steps"] == ws["train"]["decisions"] + ws["heldout"]["decisions"] + ws["dagger_rounds"][0][
        "decisions"]
    assert len(ws["dagger_rounds"]) == 1 and 0.0 <= ws["dagger_rounds"][0]["agreement"] <= 1.0
    assert raw["compute_s"] == pytest.approx(ws["wall_s"] + ppo["wall_s"], abs=0.11)  # the cloning's time counts
    assert raw["trained_steps"] == 16 and ppo["from_step"] == 0  # demonstrations are not PPO steps
    assert [r["step"] for r in read_curve(d / "curve.csv")] == [0, 16]  # point 0: the cloned policy
    PPORun.train(cfg.replace(steps=32), d, resume=True, progress=False)
    kinds = [s.get("kind") for s in json.loads((d / "config.json").read_text())["sessions"]]
    assert kinds == ["warm-start", None, None]


@pytest.mark.parametrize("change, message", [
    ({"warm_start": "no-such-planner"}, r"PPOConfig.warm_start must be None or a rule planner name, one of \["),
    ({"warm_start": "idm-mobil", "warm_start_episodes": 300, "warm_start_rounds": 3},
     r"PPOConfig.warm_start_episodes must be at most 1000 episodes with the DAgger rounds .* = 1200\), got 300"),
    ({"warm_start_epochs": 0}, r"PPOConfig.warm_start_epochs must be an integer >= 1, got 0"),
])
def test_bad_warm_start_names_the_field_and_value(change, message):
    with pytest.raises(ValueError, match=message):
        PPOConfig(env_id=ENV, **change)


def test_ctrl_c_during_the_cloning_says_how_to_go_on(tmp_path, monkeypatch):
    import agents.ppo.warm_start as ws
    from agents.ppo import TrainingInterrupted

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(ws, "collect_demonstrations", interrupted)
    cfg = PPOConfig(**SMALL, steps=16, warm_start="idm-mobil", warm_start_episodes=1, warm_start_epochs=1)
    with pytest.raises(TrainingInterrupted, match="interrupted at step 0; rerun with --resume"):
        PPORun.train(cfg, tmp_path / "run", progress=False)


def test_the_clone_is_saved_before_its_evaluation_can_be_cut(tmp_path, monkeypatch):
    """The fast twin of the slow test below (no demonstrations, no evaluation episode): a Ctrl-C in the step-0
    evaluation leaves the clone as checkpoint 0 and the cloning's session in config.json."""
    import agents.ppo.warm_start as ws
    from agents.ppo import TrainingInterrupted, resume_point

    def cut(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(ws, "warm_start", lambda model, config: {"kind": "warm-start", "wall_s": 0.0})
    monkeypatch.setattr(PPORun, "evaluate_now", cut)
    cfg = PPOConfig(**SMALL, steps=16, warm_start="idm-mobil", warm_start_episodes=1, warm_start_epochs=1)
    with pytest.raises(TrainingInterrupted, match="interrupted at step 0; rerun with --resume"):
        PPORun.train(cfg, tmp_path / "run", progress=False)
    assert resume_point(tmp_path / "run") == (tmp_path / "run" / "checkpoints" / "ppo_0.zip", 0)
    sessions = json.loads((tmp_path / "run" / "config.json").read_text())["sessions"]
    assert sessions[0]["kind"] == "warm-start" and sessions[-1]["interrupted"] is True


@pytest.mark.slow  # the fast twin: the test above
def test_the_clone_survives_a_ctrl_c_in_its_evaluation_and_resume_evaluates_it(tmp_path, monkeypatch):
    """The cloning is saved (checkpoints/ppo_0.zip) before the step-0 evaluation: cut there, --resume neither
    clones again nor loses the clone's point on the curve."""
    from agents.ppo import TrainingInterrupted

    real = PPORun.evaluate_now
    calls = []

    def cut_once(self, model, step, logger):
        calls.append(step)
        if len(calls) == 1:
            raise KeyboardInterrupt
        return real(self, model, step, logger)

    monkeypatch.setattr(PPORun, "evaluate_now", cut_once)
    cfg = PPOConfig(**SMALL, steps=16, warm_start="idm-mobil", warm_start_episodes=1, warm_start_epochs=1)
    d = tmp_path / cfg.name
    with pytest.raises(TrainingInterrupted, match="interrupted at step 0; rerun with --resume"):
        PPORun.train(cfg, d, progress=False)
    assert (d / "checkpoints" / "ppo_0.zip").exists() and not read_curve(d / "curve.csv")
    run = PPORun.train(cfg, d, resume=True, progress=False)
    assert [r["step"] for r in read_curve(d / "curve.csv")] == [0, 16] and calls == [0, 0, 16]
    kinds = [s.get("kind") for s in json.loads((d / "config.json").read_text())["sessions"]]
    assert kinds == ["warm-start", None, None] and run.trained_steps == 16  # cloned once


@pytest.mark.slow  # the script end to end (fast twins: the cloning tests above)
def test_bench_warm_start_script_writes_json(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = tmp_path / "bench.json"
    proc = subprocess.run(
        [sys.executable, str(root / "scripts" / "bench_warm_start.py"), "--rows", "1:2:1", "--epochs", "1",
         "--eval-episodes", "1", "--env-extra", '{"duration": 4}', "--out", str(out)],
        check=True, capture_output=True, text=True, timeout=300,
    )
    res = json.loads(out.read_text())
    (row,) = res["rows"]
    assert (row["frame_stack"], row["episodes"], row["rounds"]) == (1, 2, 1) and row["decisions"] > 0
    assert row["train_accuracy"] == row["warm_start"]["dagger_rounds"][0]["fit"]["accuracy"]  # the last fit's
    assert res["references"][0]["who"] == "idm-mobil" and "| clone | 1 | 2 | 1 |" in proc.stdout
