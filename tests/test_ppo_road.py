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
#: A tiny road-arm run (config.json + model.zip, ~110 kB) for the fast study test: :func:`tiny_road_run` wrote it
#: (``python -c "from tests.test_ppo_road import tiny_road_run; tiny_road_run('tests/fixtures/ppo-road')"``,
#: then only its config.json and model.zip kept); the slow test checks its PPOConfig against what that writes now.
#: Its env_config holds the column's old spelling (``"visibility_feature": false``), as rung 1's runs do.
FIXTURE_ROOT = Path(__file__).resolve().parent / "fixtures" / "ppo-road"
TINY_ROAD = dict(TINY, visibility="road", seed=0, n_steps=4, batch_size=4, steps=1)  # seed 0: a study finds s0 first


def tiny_road_run(root, **fields) -> Path:
    """Train a road-arm attention run for a few steps under ``root`` (its folder named as the study finds it);
    returns the run folder."""
    cfg = PPOConfig(**{**TINY_ROAD, **fields})
    PPORun.train(cfg, Path(root) / cfg.name, progress=False)
    return Path(root) / cfg.name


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


def _road_arm(visibility, runs, **kw):
    from agents.study.grid import Arm

    return Arm(ENV, "ppo-attn", visibility, "calibrated", tuple(str(r) for r in runs), **kw)


def test_study_arms_accept_the_road_arms_with_the_training_env_config():
    from agents.study.backends import run_serves_arm
    from agents.study.grid import PPO_ROAD_ARMS, Arm, comparisons

    assert PPO_ROAD_ARMS == tuple(ROAD_VISIBILITY_ARMS)
    fixture = read_run_config(next(FIXTURE_ROOT.iterdir()))
    for vis in PPO_ROAD_ARMS:
        arm = _road_arm(vis, ["r"])
        assert arm.name == f"ppo-attn|vis={vis}|calibrated"
        # the env a study arm evaluates on is the env its runs trained on (the run's config.json records it)
        cfg = PPOConfig(**{**TINY, "visibility": vis})
        assert arm.env_config() == env_config(ENV, vis, "calibrated", cfg.env_extra)
        assert (run_serves_arm(fixture, arm) is None) == (vis == "road")
    assert "road_visibility_constant" in run_serves_arm(fixture, _road_arm("road-constant", ["r"]))
    with pytest.raises(ValueError, match="visibility 'road' .* is for the learned planners"):
        Arm(ENV, "idm-mobil", "road", "calibrated")
    with pytest.raises(ValueError, match="arm visibility must be one of .*'road-constant'.*got 'roads'"):
        _road_arm("roads", ["r"])
    rules = [Arm(ENV, "idm-mobil", "off", "calibrated"), Arm(ENV, "worst-case-hidden", "on", "calibrated")]
    pairs = {(a, b) for _, a, b, _ in comparisons([_road_arm(v, ["r"]) for v in ("off", "road", "road-constant")]
                                                   + rules)}
    assert {("ppo-attn|vis=road|calibrated", "ppo-attn|vis=off|calibrated"),
            ("ppo-attn|vis=road|calibrated", "ppo-attn|vis=road-constant|calibrated"),
            ("ppo-attn|vis=road|calibrated", "idm-mobil|vis=off|calibrated"),
            ("ppo-attn|vis=road|calibrated", "worst-case-hidden|vis=on|calibrated"),
            ("ppo-attn|vis=off|calibrated", "worst-case-hidden|vis=on|calibrated")} <= pairs


def test_study_evaluates_a_road_arm_policy_on_the_dict_observation():
    """The fast twin of the 2-episode study part below: the committed tiny road run drives the study's env of
    its arm for a few decisions through the study's own policy builder."""
    from agents.study.backends import make_env_for, planner_for

    run = next(FIXTURE_ROOT.iterdir())
    arm = _road_arm("road", [run])
    env = make_env_for(arm)
    try:
        pol = planner_for(arm, env, str(run))
        assert isinstance(pol, PPOPolicy)
        obs, _ = env.reset(seed=10_000_000)
        assert set(obs) == {"kinematics", "road_visibility"}
        pol.reset()
        for _ in range(3):
            a = pol(obs)
            assert a in range(env.action_space.n)
            obs, *_ = env.step(a)
        with pytest.raises(ValueError, match="cannot serve arm ppo-attn|vis=both"):
            planner_for(_road_arm("both", [run]), env, str(run))
    finally:
        env.close()


@pytest.mark.slow
def test_road_arm_policy_evaluates_in_a_study_part_of_two_episodes(tmp_path):
    import csv

    from agents.study.runner import StudyConfig, run_study

    run = tiny_road_run(tmp_path / "ppo")
    committed = read_run_config(next(FIXTURE_ROOT.iterdir()))
    assert read_run_config(run)["ppo_config"] == committed["ppo_config"]  # the fixture is tiny_road_run's
    cfg = StudyConfig(scenarios=(ENV,), perceptions=("calibrated",), planners=("ppo-attn",), episodes=2,
                      ppo_scenarios=(ENV,), ppo_specs=(("road", "calibrated"),), ppo_seeds=1, ppo_steps=0,
                      ppo_dir=str(tmp_path / "ppo"), column_controls=(), workers=1, backend="serial",
                      out=str(tmp_path / "study"), progress=False)
    run_study(cfg)
    rows = list(csv.DictReader((tmp_path / "study" / "episodes.csv").open()))
    assert [(r["arm"], r["run"], int(r["eval_seed"])) for r in rows] == [
        ("ppo-attn|vis=road|calibrated", str(run), 10_000_000), ("ppo-attn|vis=road|calibrated", str(run), 10_000_001)]
    assert all(int(r["steps"]) >= 1 for r in rows)


def test_train_ppo_visibility_flag_offers_every_arm_of_the_one_table(capsys):
    from agents.arm_env import ARMS
    from agents.commands.train_ppo import parser

    ap = parser()
    for name in ARMS:
        assert ap.parse_args(["--visibility", name, "--perception", "calibrated"]).visibility == name
    with pytest.raises(SystemExit):
        ap.parse_args(["--visibility", "roads"])
    assert "invalid choice: 'roads'" in capsys.readouterr().err
    text = " ".join(ap.format_help().split())
    assert all(f"{name} (road visibility in the observation" in text for name in ROAD_VISIBILITY_ARMS)
