"""The per-object visibility column has one spelling (``"on"`` / ``"off"`` / ``"constant"``) in the envs and in the
arms of the study and PPO; the old ``True`` / ``False`` still read, with a ``DeprecationWarning`` (issue 28 item 6)."""

import json
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import envs
from agents import study
from agents.arm_env import ARMS, VISIBILITY_MODES, env_config

FAST = "simvis/highway-fast-v0"
SMALL = {"vehicles_count": 8, "perception": "oracle"}
COMMITTED_RUNS = sorted((Path(__file__).resolve().parents[1] / "results" / "ppo").glob("**/config.json"))


def _rollout(env, seed: int, steps: int = 3) -> list[np.ndarray]:
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for _ in range(steps):
        out.append(env.step(1)[0])
    return out


def test_one_spelling_in_envs_and_arms():
    assert envs.VISIBILITY_COLUMNS == ("on", "off", "constant") == tuple(VISIBILITY_MODES)
    for arm in ARMS:
        cfg = env_config(FAST, arm, "oracle")
        assert cfg["visibility_feature"] in envs.VISIBILITY_COLUMNS, (arm, cfg)
    assert gym.make(FAST).unwrapped.config["visibility_feature"] == "on"  # the default
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the new spelling warns nowhere
        for column in envs.VISIBILITY_COLUMNS:
            env = gym.make(FAST, config={**SMALL, "visibility_feature": column})
            assert env.unwrapped.config["visibility_feature"] == column
            assert env.unwrapped.observation_type.visibility_feature == column


@pytest.mark.parametrize(("old", "new"), [(True, "on"), (False, "off"), (np.bool_(True), "on")])
def test_old_spelling_reads_as_the_new_one_with_a_deprecation_warning(old, new):
    with pytest.warns(DeprecationWarning, match=f"'visibility_feature': {bool(old)} is the old spelling of '{new}'"):
        env_old = gym.make(FAST, config={**SMALL, "visibility_feature": old})
    assert env_old.unwrapped.config["visibility_feature"] == new  # the config holds the one spelling
    env_new = gym.make(FAST, config={**SMALL, "visibility_feature": new})
    assert env_old.observation_space == env_new.observation_space
    for a, b in zip(_rollout(env_old, seed=4), _rollout(env_new, seed=4)):
        np.testing.assert_array_equal(a, b)
    with pytest.warns(DeprecationWarning):  # a reconfigure too
        env_new.reset(options={"config": {"visibility_feature": old}})
    assert env_new.unwrapped.config["visibility_feature"] == new


@pytest.mark.parametrize("bad", ["yes", "True", 1, 0, None, "ON"])
def test_bad_spelling_is_one_line_naming_the_key(bad):
    with pytest.raises(ValueError, match=r"^config key 'visibility_feature': expected 'on', 'off' or 'constant', "
                                         rf"got {bad!r}$".replace("(", r"\(").replace(")", r"\)")):
        gym.make(FAST, config={"visibility_feature": bad})


def test_committed_ppo_runs_serve_their_arms_through_the_alias():
    """Every committed run (its ``env_config`` has the old ``true`` / ``false``, or ``"constant"``) still serves
    the study arm it was trained for; the old spelling is said with a DeprecationWarning, and a run of the other
    column is still refused."""
    assert len(COMMITTED_RUNS) >= 60, COMMITTED_RUNS
    old = 0
    for path in COMMITTED_RUNS:
        raw = json.loads(path.read_text())
        pc = raw["ppo_config"]
        planner = ("ppo-attn" if pc.get("policy") == "ego-attention" else
                   "ppo-guard" if pc.get("lane_change_guard") else "ppo")
        arm = study.Arm(pc["env_id"], planner, pc["visibility"], pc["perception"], (str(path.parent),),
                        env_extra=json.dumps(pc.get("env_extra") or {}))
        spelled = raw["env_config"]["visibility_feature"]
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            assert study.run_serves_arm(raw, arm) is None, path
        said = [w for w in caught if issubclass(w.category, DeprecationWarning) and "old spelling" in str(w.message)]
        assert bool(said) == isinstance(spelled, bool), (path, spelled, caught)
        old += isinstance(spelled, bool)
        if pc["visibility"] in ("on", "off"):
            other = study.Arm(pc["env_id"], planner, "off" if pc["visibility"] == "on" else "on", pc["perception"],
                              (str(path.parent),), env_extra=json.dumps(pc.get("env_extra") or {}))
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                why = study.run_serves_arm(raw, other)
            assert why and "visibility_feature" in why, (path, why)
    assert old >= 50  # the committed runs do use the old spelling


def test_a_bad_committed_spelling_is_named():
    arm = study.Arm("simvis/intersection-v0", "ppo", "on", "occluded", ("r",))
    bad = {"env_id": "simvis/intersection-v0", "env_config": {**arm.env_config(), "visibility_feature": "yes"}}
    why = study.run_serves_arm(bad, arm)
    assert why == "config.json env_config 'visibility_feature': expected 'on', 'off' or 'constant', got 'yes'"
