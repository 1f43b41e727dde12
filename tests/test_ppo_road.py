"""PPO arms with road visibility (issue 30): the arms' env configs, the Dict observation through the frame stack,
the Dict-aware attention extractor, the warm start on Dict demonstrations, save / reload / act; old arms unchanged."""

from pathlib import Path

import numpy as np
import pytest
import torch
from gymnasium import spaces

from agents import study
from agents.arm_env import ROAD_VISIBILITY_ARMS
from agents.frame_stack import ObsStack, newest_frame
from agents.ppo import PPOConfig, PPOPolicy, PPORun, env_config, make_train_env, make_vec_env, read_run_config
from agents.ppo.road_features import RoadAttentionExtractor
from agents.ppo.run import atomic_save, new_model
from agents.ppo.warm_start import behaviour_clone, collect_demonstrations

ENV = "simvis/intersection-fast-v0"
TINY = dict(env_id=ENV, perception="calibrated", seed=1, n_steps=32, batch_size=32, n_epochs=1,
            policy="ego-attention", attention_dim=8, attention_heads=2, net_arch=(8,), checkpoint_every=64,
            eval_every=0, eval_episodes=1, env_extra=study.SCENARIO_CONFIG.get(ENV, {}))
COMMITTED = Path(__file__).resolve().parents[1] / "results/ppo/intersection-attn-bc-lr1e-4"


def test_road_arms_env_configs_and_run_names():
    assert env_config(ENV, "road", "calibrated") == {
        "visibility_feature": "off", "perception": "calibrated", "road_visibility_observation": True}
    assert env_config(ENV, "both", "calibrated")["visibility_feature"] == "on"
    assert env_config(ENV, "road-constant", "calibrated")["road_visibility_constant"] is True
    assert "road_visibility_observation" not in env_config(ENV, "on", "calibrated")
    names = [PPOConfig(**TINY, visibility=v, warm_start="idm-mobil").name for v in ROAD_VISIBILITY_ARMS]
    assert names == [f"intersection-fast-v0-{v}-calibrated-attn-bc-idm-mobil-s1" for v in ("road", "both",
                                                                                           "road-constant")]
    with pytest.raises(ValueError, match="PPOConfig.visibility must be one of .*got 'roads'"):
        PPOConfig(**TINY, visibility="roads")


def test_committed_configs_load_with_their_folder_names():
    dirs = sorted(p for p in COMMITTED.iterdir() if (p / "config.json").exists())
    assert dirs
    for d in dirs:
        assert PPOConfig.from_dict(read_run_config(d)["ppo_config"]).name == d.name


def test_road_arm_observes_a_dict_whose_kinematics_are_the_column_arms_array():
    obs = {}
    for vis in ("off", "on", "road", "both", "road-constant"):
        env = make_train_env(PPOConfig(**TINY, visibility=vis), monitor=False)
        try:
            obs[vis], _ = env.reset(seed=7)
            space = env.observation_space
        finally:
            env.close()
        if vis in ("off", "on"):
            assert isinstance(space, spaces.Box) and space.shape == obs[vis].shape
        else:
            assert isinstance(space, spaces.Dict) and set(space.spaces) == {"kinematics", "road_visibility"}
            assert space["road_visibility"].shape[2] == 4 and space.contains(obs[vis])
    np.testing.assert_array_equal(obs["road"]["kinematics"], obs["off"])
    np.testing.assert_array_equal(obs["both"]["kinematics"], obs["on"])
    np.testing.assert_array_equal(obs["road-constant"]["kinematics"], obs["off"])
    road, const = obs["road"]["road_visibility"][0], obs["road-constant"]["road_visibility"][0]
    present = const[:, 0] == 1
    assert present.any()
    np.testing.assert_array_equal(const[present, 2:], 1.0)  # the control: nothing hidden anywhere
    assert (road[:, 2:] < 1).any()  # the calibrated junction hides something from the ego at its start


def test_dict_stack_is_the_per_key_stack():
    s, a, b = ObsStack(2), ObsStack(2), ObsStack(2)
    o1 = {"kinematics": np.full((3, 2), 0.5), "road_visibility": np.full((4, 4), 2.0)}
    o2 = {"kinematics": np.full((3, 2), -0.25), "road_visibility": np.zeros((4, 4))}
    s.reset(o1)
    got = s.push(o2)
    a.reset(o1["kinematics"])
    b.reset(o1["road_visibility"])
    np.testing.assert_array_equal(got["kinematics"], a.push(o2["kinematics"]))
    np.testing.assert_array_equal(got["road_visibility"], b.push(o2["road_visibility"]))
    np.testing.assert_array_equal(newest_frame(got), o2["kinematics"].astype(np.float32))
    with pytest.raises(ValueError, match="differs from the stack"):
        s.push({"kinematics": np.zeros((2, 2)), "road_visibility": np.zeros((4, 4))})


def test_extractor_reads_both_keys_and_keeps_the_vehicle_order_invariance():
    torch.manual_seed(0)
    space = spaces.Dict({"kinematics": spaces.Box(-1, 1, (1, 4, 3), np.float32),
                         "road_visibility": spaces.Box(0, 1, (1, 5, 4), np.float32)})
    ext = RoadAttentionExtractor(space, embed_dim=8, heads=2, road_dim=6)
    kin = torch.rand(1, 1, 4, 3) + 0.1
    road = torch.rand(1, 1, 5, 4)
    base = ext({"kinematics": kin, "road_visibility": road})
    swapped = kin[:, :, [0, 2, 1, 3]]  # vehicles 1 and 2 exchanged: the same scene
    torch.testing.assert_close(ext({"kinematics": swapped, "road_visibility": road}), base)
    assert not torch.allclose(ext({"kinematics": kin, "road_visibility": 1 - road}), base)
    assert not torch.allclose(ext({"kinematics": kin * 0.5, "road_visibility": road}), base)
    with pytest.raises(ValueError, match="Dict observation with keys"):
        RoadAttentionExtractor(space["kinematics"])


def test_dict_model_clones_saves_reloads_and_acts(tmp_path):
    """The fast twin of the slow run below: a MultiInputPolicy model cloned on one episode of Dict demonstrations,
    saved, reloaded and acting."""
    from stable_baselines3 import PPO

    cfg = PPOConfig(**TINY, visibility="both")
    vec = make_vec_env(cfg)
    try:
        model = new_model(cfg, vec)
    finally:
        vec.close()
    assert isinstance(model.policy.features_extractor, RoadAttentionExtractor)
    demos = collect_demonstrations(cfg, "idm-mobil", [123])
    assert set(demos.obs) == {"kinematics", "road_visibility"} and len(demos.obs["kinematics"]) == len(demos)
    before = [p.detach().clone() for p in model.policy.features_extractor.road.parameters()]
    fit = behaviour_clone(model, demos, epochs=2, holdout=0.0)
    assert fit["train"]["decisions"] == len(demos)
    after = list(model.policy.features_extractor.road.parameters())
    assert any(not torch.equal(a, b) for a, b in zip(before, after))  # the road block is trained too
    atomic_save(model, tmp_path / "m.zip")
    again = PPO.load(tmp_path / "m.zip", device="cpu")
    first = {k: v[:3] for k, v in demos.obs.items()}
    np.testing.assert_array_equal(again.predict(first, deterministic=True)[0],
                                  model.predict(first, deterministic=True)[0])


@pytest.mark.slow
def test_road_arm_trains_warm_started_reloads_and_drives_as_a_planner(tmp_path):
    cfg = PPOConfig(**{**TINY, "eval_every": 128}, visibility="road", steps=256, warm_start="idm-mobil",
                    warm_start_episodes=2, warm_start_epochs=1)
    run = PPORun.train(cfg, tmp_path / cfg.name, progress=False)
    assert run.trained_steps == 256 and run.meta["sessions"][0]["kind"] == "warm-start"
    pol = PPOPolicy(tmp_path / cfg.name)
    best = PPOPolicy(tmp_path / cfg.name, best=True)
    env = make_train_env(cfg, monitor=False).unwrapped  # the raw env: the policy stacks by itself
    try:
        obs, _ = env.reset(seed=11)
        pol.reset()
        best.reset()
        for _ in range(5):
            a = pol(obs)
            assert a in range(env.action_space.n) and best(obs) in range(env.action_space.n)
            obs, *_ = env.step(a)
    finally:
        env.close()


def test_committed_column_model_still_loads_and_acts():
    run_dir = COMMITTED / "intersection-fast-v0-on-calibrated-attn-bc-idm-mobil-s0"
    pol = PPOPolicy(run_dir)
    assert isinstance(pol.model.observation_space, spaces.Box)
    env = make_train_env(pol.run.config, monitor=False).unwrapped
    try:
        obs, _ = env.reset(seed=3)
        pol.reset()
        acts = []
        for _ in range(3):
            acts.append(pol(obs))
            obs, *_ = env.step(acts[-1])
    finally:
        env.close()
    assert all(a in range(env.action_space.n) for a in acts)
