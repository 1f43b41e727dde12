"""The policy input: normalised, the last k observations stacked oldest first, the visibility column's three modes."""

import numpy as np
import pytest

from agents.frame_stack import FrameStack, ObsStack, normalize
from agents.ppo import PPOConfig, env_config, make_env, make_train_env

ENV = "simvis/intersection-fast-v0"


def test_stack_shape_and_order():
    s = ObsStack(3)
    frames = [np.full((2, 4), v, dtype=np.float32) for v in (0.1, 0.2, 0.3, 0.4)]
    out = s.reset(frames[0])
    assert out.shape == (3, 2, 4) and np.all(out == np.float32(0.1))  # k copies of the first observation
    s.push(frames[1])
    out = s.push(frames[2])
    assert [float(out[i, 0, 0]) for i in range(3)] == pytest.approx([0.1, 0.2, 0.3])  # oldest first
    out = s.push(frames[3])
    assert [float(out[i, 1, 3]) for i in range(3)] == pytest.approx([0.2, 0.3, 0.4])  # the oldest dropped
    out[:] = 9  # the caller's copy: the stack is unchanged
    assert float(s.push(frames[0])[0, 0, 0]) == pytest.approx(0.3)
    with pytest.raises(ValueError, match=r"observation shape \(3, 4\) differs"):
        s.push(np.zeros((3, 4)))
    with pytest.raises(ValueError, match="frame_stack must be an integer >= 1, got 0"):
        ObsStack(0)


def test_normalize_clips_and_removes_nan():
    a = normalize([[2.0, -3.0, np.nan, np.inf, 0.25]])
    assert a.dtype == np.float32 and a.tolist() == [[1.0, -1.0, 0.0, 1.0, 0.25]]


def test_wrapper_on_the_env_stacks_the_env_observations_in_order():
    raw = make_env(ENV, env_config(ENV, "on", "calibrated"))
    env = FrameStack(raw, 3)
    obs, _ = env.reset(seed=11)
    ref = make_env(ENV, env_config(ENV, "on", "calibrated"))  # the same episode, unwrapped
    r0, _ = ref.reset(seed=11)
    history = [normalize(r0)]
    assert obs.shape == (3, *raw.observation_space.shape) and env.observation_space.contains(obs)
    for action in (1, 2, 2):
        obs, *_ = env.step(action)
        history.append(normalize(ref.step(action)[0]))
        want = np.stack(([history[0]] * 3 + history)[-3:])
        np.testing.assert_array_equal(obs, want)
        assert env.observation_space.contains(obs) and np.abs(obs).max() <= 1.0


@pytest.mark.parametrize("vis, extra", [("off", 0), ("on", 1), ("constant", 1)])
def test_visibility_column_modes(vis, extra):
    env = make_train_env(PPOConfig(env_id=ENV, visibility=vis, perception="calibrated", frame_stack=2), monitor=False)
    base = make_env(ENV, env_config(ENV, "off", "calibrated")).observation_space.shape
    obs, _ = env.reset(seed=3)
    assert obs.shape == (2, base[0], base[1] + extra)
    if vis != "off":
        listed = obs[-1, :, 0] > 0  # presence
        col = obs[-1, :, -1]
        assert col[0] == 1.0  # the ego row
        if vis == "constant":
            assert np.all(col[listed] == 1.0)
        assert np.all(col[~listed] == 0.0) and np.all((col >= 0) & (col <= 1))
