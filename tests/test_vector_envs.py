"""gymnasium's vector envs on every simvis id: sub-envs with different numbers of vehicles step together."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import envs

#: Ids whose sub-envs are cheap enough to step 3 x 50 times in the default run (highway-v0 simulates at 15 Hz
#: with every vehicle checking collisions: about 4 steps/s here).
FAST_IDS = [i for i in envs.ENV_IDS if i != "simvis/highway-v0"]


def step_vector(vec, steps: int = 50) -> None:
    obs, infos = vec.reset(seed=[0, 1, 2])
    assert obs.shape[0] == 3
    seen_counts = set()
    for _ in range(steps):
        obs, reward, term, trunc, infos = vec.step(vec.action_space.sample())
        assert np.isfinite(obs).all() and reward.shape == (3,)
        tables = infos["vehicles"]
        assert tables.shape == (3,)
        for k in range(3):
            if infos["_vehicles"][k]:
                t = tables[k]
                assert len(t["id"]) == len(t["visibility"]) == len(t["perceived_x"])
                seen_counts.add(len(t["id"]))
        assert infos["collision_id"].shape == (3,)
    assert seen_counts  # the tables reached the caller


def step_vector_of(kind: str, env_id: str) -> None:
    """Build a Sync or Async vector env of 3 sub-envs of ``env_id``, step it, close it."""
    cls = gym.vector.SyncVectorEnv if kind == "sync" else gym.vector.AsyncVectorEnv
    vec = cls([lambda: gym.make(env_id) for _ in range(3)])
    try:
        step_vector(vec)
    finally:
        vec.close()


@pytest.mark.parametrize(
    ("kind", "env_id"), [("sync", i) for i in FAST_IDS] + [("async", "simvis/intersection-fast-v0")]
)
def test_vector_env_steps(kind, env_id):
    step_vector_of(kind, env_id)


@pytest.mark.slow
@pytest.mark.parametrize("env_id", list(envs.ENV_IDS))
@pytest.mark.parametrize("kind", ["sync", "async"])
def test_vector_env_every_id_slow(env_id, kind):
    step_vector_of(kind, env_id)
