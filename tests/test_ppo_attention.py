"""Ego-attention policy input (agents.ppo.attention): invariances, masking, frame ages, config, a run end to end."""

import numpy as np
import pytest
import torch

from agents.ppo import PPOConfig, PPORun
from agents.ppo.attention import EgoAttentionExtractor, policy_kwargs

gym = pytest.importorskip("gymnasium")


def _extractor(frames, rows, columns, seed=0, **kw):
    torch.manual_seed(seed)
    space = gym.spaces.Box(-1, 1, shape=(frames, rows, columns), dtype=np.float32)
    ext = EgoAttentionExtractor(space, **{"embed_dim": 16, "heads": 2, **kw})
    ext.eval()
    return ext


def _scene(rng, frames, rows, columns, present):
    """Random rows; row 0 is the ego, rows ``present..`` are padding (zeros, as highway-env pads)."""
    obs = rng.uniform(-1, 1, (frames, rows, columns)).astype(np.float32)
    obs[:, :, 0] = 1.0  # presence
    obs[:, present:] = 0.0
    return torch.as_tensor(obs)[None]


def test_features_do_not_depend_on_the_order_of_the_vehicle_rows():
    rng = np.random.default_rng(0)
    ext = _extractor(1, 6, 5)
    obs = _scene(rng, 1, 6, 5, present=5)
    perm = obs[:, :, [0, 3, 1, 4, 2, 5]]  # vehicles shuffled among rows 1..4, the ego and the padding kept
    with torch.no_grad():
        a, b = ext(obs), ext(perm)
    assert a.shape == (1, 32)
    assert torch.allclose(a, b, atol=1e-6)
    moved = obs.clone()
    moved[0, 0, 2, 1] += 0.5  # one vehicle moves: the features change (the layer is not blind to the vehicles)
    with torch.no_grad():
        assert not torch.allclose(ext(moved), a, atol=1e-4)


def test_padding_rows_are_masked_out():
    """The same vehicles with 4 padding rows or with none give the same features (the weights do not depend on the
    number of rows): the padding takes no part in the attention."""
    rng = np.random.default_rng(1)
    short = _extractor(1, 3, 4)
    long = _extractor(1, 7, 4, seed=1)
    long.load_state_dict(short.state_dict())
    obs = _scene(rng, 1, 3, 4, present=3)
    padded = torch.zeros(1, 1, 7, 4)
    padded[:, :, :3] = obs
    with torch.no_grad():
        assert torch.allclose(short(obs), long(padded), atol=1e-6)


def test_frames_are_tokens_of_their_own_with_their_age():
    rng = np.random.default_rng(2)
    ext = _extractor(2, 4, 3)
    obs = _scene(rng, 2, 4, 3, present=4)
    with torch.no_grad():
        base = ext(obs)
        # rows of the older frame shuffled: each (frame, row) is a token, so the order of rows does not matter
        assert torch.allclose(ext(obs[:, :, [0, 2, 3, 1]]), base, atol=1e-6)
        # the two frames swapped: the query is the newest ego row and each token knows its age, so it does
        assert not torch.allclose(ext(obs.flip(1)), base, atol=1e-4)


def test_a_vehicle_only_in_the_older_frame_still_counts():
    """A vehicle that went out of sight (padding in the newest frame, present in the older) changes the features:
    with a frame stack the policy can remember it."""
    rng = np.random.default_rng(3)
    ext = _extractor(2, 3, 4)
    obs = _scene(rng, 2, 3, 4, present=2)
    gone = obs.clone()
    gone[0, 0, 2] = torch.tensor([1.0, 0.3, -0.2, 0.5])
    with torch.no_grad():
        assert not torch.allclose(ext(gone), ext(obs), atol=1e-4)


def test_bad_shapes_and_sizes_are_named():
    with pytest.raises(ValueError, match=r"\(frames, vehicles, features\) observation, got shape \(4, 3\)"):
        EgoAttentionExtractor(gym.spaces.Box(-1, 1, shape=(4, 3)))
    with pytest.raises(ValueError, match=r"embed_dim \(10\) must be a multiple of heads \(4\)"):
        EgoAttentionExtractor(gym.spaces.Box(-1, 1, shape=(1, 4, 3)), embed_dim=10, heads=4)
    with pytest.raises(ValueError, match="policy must be one of \\['mlp', 'ego-attention'\\], got 'cnn'"):
        policy_kwargs("cnn", (64,))


def test_config_policy_fields():
    cfg = PPOConfig(env_id="simvis/intersection-fast-v0", visibility="off", perception="calibrated",
                    policy="ego-attention")
    assert cfg.name == "intersection-fast-v0-off-calibrated-attn-s0"
    assert PPOConfig.from_dict(cfg.to_dict()) == cfg
    old = cfg.to_dict()
    for key in ("policy", "attention_dim", "attention_heads"):  # a config.json written before the field existed
        old.pop(key)
    assert PPOConfig.from_dict(old).policy == "mlp"
    with pytest.raises(ValueError, match="PPOConfig.policy must be one of \\['mlp', 'ego-attention'\\], got 'rnn'"):
        PPOConfig(policy="rnn")
    with pytest.raises(ValueError, match="PPOConfig.attention_dim must be a multiple of attention_heads \\(3\\)"):
        PPOConfig(attention_dim=64, attention_heads=3)


def _any_row_rule(n, rows, seed):
    """Decisions of a rule no single row slot decides: SLOWER (0) if any present vehicle is within 0.5 of the ego
    (in the two position columns), else IDLE (1). The ego is anywhere near the origin, the vehicles sit in random
    rows and the other rows are padding."""
    from agents.ppo.warm_start import Demonstrations

    rng = np.random.default_rng(seed)
    obs = np.zeros((n, 1, rows, 3), np.float32)
    obs[:, 0, 0, 0] = 1.0
    obs[:, 0, 0, 1:] = rng.uniform(-0.5, 0.5, (n, 2))
    count = rng.integers(1, rows, n)
    for i in range(n):
        slots = rng.permutation(np.arange(1, rows))[: count[i]]
        obs[i, 0, slots, 0] = 1.0
        obs[i, 0, slots, 1:] = rng.uniform(-1, 1, (count[i], 2))
    near = (np.linalg.norm(obs[:, 0, :, 1:] - obs[:, 0, :1, 1:], axis=-1) < 0.5) & (obs[:, 0, :, 0] == 1.0)
    near[:, 0] = False
    actions = np.where(near.any(axis=1), 0, 1).astype(np.int64)
    return Demonstrations(obs=obs, actions=actions, driven=actions, returns=np.zeros(n, np.float32),
                          episode=np.arange(n) // 10, crashed=np.zeros(n // 10, bool), arrived=np.ones(n // 10, bool))


class _Model:
    """The part of an SB3 model the cloning touches: a real SB3 actor-critic policy of a ``policy_kwargs``."""

    def __init__(self, shape, **kwargs):
        from stable_baselines3.common.policies import ActorCriticPolicy

        torch.manual_seed(0)
        self.policy = ActorCriticPolicy(gym.spaces.Box(-1, 1, shape, np.float32), gym.spaces.Discrete(3),
                                        lambda _: 3e-4, **kwargs)


def test_attention_clones_a_rule_over_any_row_that_the_flat_mlp_does_not(one_torch_thread):
    from agents.ppo.warm_start import behaviour_clone

    demos = _any_row_rule(3000, 8, 4)
    assert 0.3 < demos.actions.mean() < 0.7  # both actions are common
    attention = behaviour_clone(_Model((1, 8, 3), **policy_kwargs("ego-attention", (32,), 32, 2)), demos, epochs=60,
                                learning_rate=3e-3, seed=0)
    assert attention["heldout"]["accuracy"] >= 0.95, attention
    # the same budget for SB3's MLP over the flattened rows (what the intersection runs used): it must learn the
    # rule once per row slot, and it does not get there -- so the rule does test what attention adds
    mlp = behaviour_clone(_Model((1, 8, 3), **policy_kwargs("mlp", (64, 64))), demos, epochs=60, learning_rate=3e-3,
                          seed=0)
    assert mlp["heldout"]["accuracy"] < 0.9, mlp


def test_an_attention_run_trains_resumes_and_reloads(tmp_path):
    cfg = PPOConfig(env_id="simvis/intersection-fast-v0", visibility="on", perception="calibrated", policy="ego-attention",
                    attention_dim=16, attention_heads=2, n_steps=16, batch_size=16, n_epochs=1, net_arch=(16,),
                    checkpoint_every=16, eval_every=0, eval_episodes=1, env_extra={"duration": 4}, steps=16)
    run_dir = tmp_path / cfg.name
    run = PPORun.train(cfg, run_dir, progress=False)
    assert run.trained_steps == 16
    assert isinstance(run.model.policy.features_extractor, EgoAttentionExtractor)
    more = PPORun.train(cfg.replace(steps=32), run_dir, resume=True, progress=False)
    assert more.trained_steps == 32
    loaded = PPORun.load(run_dir)
    assert isinstance(loaded.model.policy.features_extractor, EgoAttentionExtractor)
    obs = np.zeros(loaded.model.observation_space.shape, np.float32)
    obs[0, 0, 0] = 1.0
    assert loaded.predict(obs) == more.predict(obs)
    with pytest.raises(ValueError, match="--resume: policy differs"):
        PPORun.train(cfg.replace(policy="mlp", steps=48), run_dir, resume=True, progress=False)
