"""agents.ppo.behaviour and scripts/ppo_behaviour.py: what a PPO run does that its clone does not.

References: hand-built speed / distance traces with their classes worked out by hand (every threshold's edge),
a hand-counted cross-tab, the attention weights recomputed from the layer's own projection matrices (softmax of
scaled dot products, padding masked), the saliency against a float64 central difference of the same policy,
and the zone distance against the ego's own kinematics (it falls by the distance driven).
"""

from __future__ import annotations

import copy
import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from agents.ppo import behaviour as bh
from agents.ppo.behaviour import (
    APPROACHES,
    BEHAVIOUR_SEED_BASE,
    Approach,
    ApproachThresholds,
    Behaviour,
    EpisodeTrace,
    classify_approach,
    crosstab,
)

FIXTURE = Path(__file__).resolve().parent / "fixtures" / "ppo-road" / "intersection-fast-v0-road-calibrated-attn-s0"


def kind(speed, distance, dt=1.0, **thresholds):
    return classify_approach(speed, distance, dt, ApproachThresholds(**thresholds)).kind


# ------------------------------------------------------------------------------------------ the classifier
def test_classes_of_hand_built_traces():
    # go: 9 m/s all the way into the zone
    assert kind([9, 9, 9, 9], [27, 18, 9, 0]) == "go"
    # wait: brakes to 0.2 m/s, waits two states, goes; stopped 2 states x 1 s, creep band 1 state (4 m/s)
    assert classify_approach([9, 4, 0.2, 0.2, 4, 9], [30, 22, 19, 19, 15, -1], 1.0) == Approach("wait", 5, 2.0, 1.0)
    # creep: 4.5 m/s for 4 states (4 s >= 3 s), then in
    assert kind([9, 4.5, 4.5, 4.5, 4.5, 9], [30, 20, 16, 11, 7, -2]) == "creep"
    # never: stops and the episode ends before the zone (a timeout or a crash: the outcome column tells)
    assert kind([9, 0, 0, 0], [20, 12, 12, 12]) == "never"
    # none: no zone on the route
    assert kind([9, 9, 9], [math.nan] * 3) == "none"


def test_stop_speed_edge():
    # exactly the stop speed is not stopped (strictly below is); 3 s at it is a creep (the band is closed)
    assert kind([9, 0.5, 0.5, 0.5, 9], [30, 25, 24, 23, -1]) == "creep"
    assert kind([9, 0.5, 0.4999, 0.5, 9], [30, 25, 24, 23, -1]) == "wait"
    assert kind([9, 0.7, 9], [30, 25, -1], stop_speed=0.8, creep_s=5) == "wait"


def test_creep_speed_and_duration_edges():
    assert kind([9, 5.0, 5.0, 5.0, 9], [30, 25, 20, 15, -1]) == "creep"  # 5.0 is inside the band
    assert kind([9, 5.0, 5.01, 5.0, 9], [30, 25, 20, 15, -1]) == "go"  # broken by 5.01: runs of 1
    assert kind([9, 4, 4, 9], [30, 26, 22, -1]) == "go"  # 2 s < 3 s
    assert kind([9, 4, 4, 9, 4, 4, 9], [60, 56, 52, 43, 39, 35, -1]) == "go"  # two 2 s runs are not 3 s
    # in seconds, not states: 5 Hz, 15 states of 0.2 s = 3 s is a creep, 14 is not
    assert kind([9] + [3] * 15 + [9], [40] + [30 - i for i in range(15)] + [-1], dt=0.2) == "creep"
    assert kind([9] + [3] * 14 + [9], [40] + [30 - i for i in range(14)] + [-1], dt=0.2) == "go"
    assert classify_approach([9] + [3] * 15 + [9], [40] + [30 - i for i in range(15)] + [-1], 0.2).creep_s == \
        pytest.approx(3.0)


def test_entry_is_the_first_state_at_or_past_the_zone():
    assert classify_approach([9, 9, 9], [10, 0.0, -9], 1.0).entry == 1  # distance 0 is in the zone
    assert classify_approach([9, 9, 9], [10, 1e-9, -9], 1.0).entry == 2
    # what happens in or after the zone does not count: a stop there is still a go
    assert kind([9, 9, 0, 0, 9], [18, 0, -2, -2, -11]) == "go"
    # the zone out of sight (NaN) at first, then seen: classified from all the states before it
    assert kind([9, 0.1, 9, 9], [math.nan, math.nan, 4, -5]) == "wait"
    assert kind([9, 9], [math.nan, 5]) == "never"


def test_bad_traces_and_thresholds_are_one_line_errors():
    with pytest.raises(ValueError, match=r"shapes \(2,\) and \(3,\)"):
        classify_approach([1, 2], [1, 2, 3], 1.0)
    with pytest.raises(ValueError, match="speed must be finite, got nan at state 1"):
        classify_approach([1, math.nan], [1, 2], 1.0)
    with pytest.raises(ValueError, match="dt must be a number > 0, got 0"):
        classify_approach([1], [1], 0)
    with pytest.raises(ValueError, match=r"creep_speed \(0.3\) must be above stop_speed \(0.5\)"):
        ApproachThresholds(creep_speed=0.3)
    with pytest.raises(ValueError, match=r"ApproachThresholds.creep_s must be a number > 0, got -1"):
        ApproachThresholds(creep_s=-1)


def test_crosstab_of_a_hand_built_table():
    rows = [{"clone": "go", "ppo": "wait"}, {"clone": "go", "ppo": "wait"}, {"clone": "go", "ppo": "go"},
            {"clone": "wait", "ppo": "creep"}, {"clone": "never", "ppo": "wait"}]
    tab = crosstab(rows)
    assert list(tab) == list(APPROACHES) and all(list(r) == list(APPROACHES) for r in tab.values())
    assert tab["go"] == {"go": 1, "wait": 2, "creep": 0, "never": 0, "none": 0}
    assert tab["wait"]["creep"] == 1 and tab["never"]["wait"] == 1
    assert sum(map(sum, (r.values() for r in tab.values()))) == 5
    with pytest.raises(ValueError, match="row 1 has clone='stop', ppo='go'"):
        crosstab([{"clone": "go", "ppo": "go"}, {"clone": "stop", "ppo": "go"}])


def test_default_seeds_are_held_out():
    from agents.ppo.config import EVAL_SEED_BASE, TRAIN_SEED_LIMIT
    from agents.ppo.curve import validation_seeds
    from agents.ppo.warm_start import demo_seeds

    seeds = bh.behaviour_seeds(100_000)
    assert seeds[0] == BEHAVIOUR_SEED_BASE == 7_000_000
    used = set(validation_seeds(200_000)) | {s for k in range(5) for s in demo_seeds(k, 1000)}
    assert not used & set(seeds)
    assert min(seeds) >= TRAIN_SEED_LIMIT * 1000 and max(seeds) < 9_000_000 < EVAL_SEED_BASE  # below dev / test
    assert {bh.seed_range(s) for s in seeds} == {"behaviour"}
    assert [bh.seed_range(s) for s in (999_999, 2_000_000, 5_000_199, 9_000_000, 10_000_000)] == [
        "training", "demonstrations", "validation", "study development", "study test"]
    with pytest.raises(ValueError, match="episodes must be an integer >= 1, got 0"):
        bh.behaviour_seeds(0)


# ------------------------------------------------------------------------------------------ the policy
@pytest.fixture(scope="module")
def model():
    from agents.ppo import PPORun

    return PPORun.load(FIXTURE).model


def synthetic_inputs(space, present=(3, 1, 15), seed=0):
    """Model inputs in the fixture's observation space: the ego and ``present[i] - 1`` vehicles, the other
    rows all-zero padding; a random road block."""
    rng = np.random.default_rng(seed)
    kin_shape, road_shape = space["kinematics"].shape, space["road_visibility"].shape
    out = []
    for n in present:
        kin = np.zeros(kin_shape, np.float32)
        kin[:, :n] = rng.uniform(-1, 1, (kin_shape[0], n, kin_shape[2])).astype(np.float32)
        kin[:, :n, 0] = 1.0  # presence
        out.append({"kinematics": kin, "road_visibility": rng.uniform(0, 1, road_shape).astype(np.float32)})
    return out


def manual_attention(ext, kin: np.ndarray) -> np.ndarray:
    """The ego query's weights, mean over heads, from the layer's weights: the row embedding of
    ``EgoAttentionExtractor`` (features and their difference from the newest ego row), then softmax(q k / sqrt d)
    per head over the non-padding tokens."""
    import torch

    with torch.no_grad():
        x = torch.as_tensor(kin, dtype=torch.float32)  # (B, k, V, F)
        b, frames, rows, _ = x.shape
        assert frames == 1, "the fixture has one frame"
        pad = (x == 0).all(dim=-1).reshape(b, -1)
        pad[:, 0] = False
        tokens = ext.embed(torch.cat([x, x - x[:, -1:, :1]], dim=-1).reshape(b, rows, -1))
        mha = ext.attention
        e, h = mha.embed_dim, mha.num_heads
        wq, wk = mha.in_proj_weight[:e], mha.in_proj_weight[e:2 * e]
        bq, bk = mha.in_proj_bias[:e], mha.in_proj_bias[e:2 * e]
        q = (tokens[:, :1] @ wq.T + bq).reshape(b, 1, h, e // h)
        k = (tokens @ wk.T + bk).reshape(b, rows, h, e // h)
        scores = torch.einsum("bqhd,bkhd->bhqk", q, k) / math.sqrt(e // h)
        scores = scores.masked_fill(pad[:, None, None, :], float("-inf"))
        return scores.softmax(dim=-1).mean(dim=1)[:, 0].numpy(), pad.numpy()


def test_attention_weights_sum_to_one_and_match_a_manual_forward(model):
    inputs = synthetic_inputs(model.observation_space)
    w, pad = bh.attention_weights(model.policy, inputs)
    assert w.shape == (3, 15) and pad.shape == (3, 15)
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-6)
    assert (w[pad] == 0).all() and pad.sum(axis=1).tolist() == [12, 14, 0]
    ref, ref_pad = manual_attention(bh.ego_attention(model.policy), np.stack([x["kinematics"] for x in inputs]))
    np.testing.assert_array_equal(pad, ref_pad)
    np.testing.assert_allclose(w, ref, rtol=1e-5, atol=1e-7)
    assert w[1, 0] == pytest.approx(1.0)  # the ego alone attends to itself
    # the hook is gone: the policy's own forward (need_weights=False) still gives the same action
    a, _ = model.predict(inputs[0], deterministic=True)
    assert int(a) == int(bh.road_saliency(model.policy, inputs[:1])[0][0])


def test_attention_summary_by_row_kind(model):
    inputs = synthetic_inputs(model.observation_space)
    w, _ = bh.attention_weights(model.policy, inputs)
    s = bh.attention_summary(model.policy, inputs, has_visibility=False, ranks=3)
    assert s["steps"] == 3 and sum(s["mean"].values()) == pytest.approx(1.0)
    assert s["mean"]["ego"] == pytest.approx(w[:, 0].mean())
    assert s["mean"]["vehicle rank 2"] == pytest.approx((w[0, 2] + 0 + w[2, 2]) / 3)  # absent at step 1: 0
    assert s["mean"]["vehicle rank >3"] == pytest.approx(w[2, 4:].sum() / 3)
    assert s["present"]["vehicle rank 1"] == 2 and s["present"]["padding"] == 2 and s["mean"]["padding"] == 0
    assert list(s["mean"]) == ["ego", "vehicle rank 1", "vehicle rank 2", "vehicle rank 3", "vehicle rank >3",
                               "padding"]


def test_token_kinds_by_visibility():
    kin = np.zeros((1, 1, 5, 3))
    kin[0, 0, :4] = [[1, 0, 1], [1, 0, 0.49], [1, 0, 0.5], [1, 0, 1]]
    pad = np.array([[False, False, False, False, True]])
    assert bh.token_kinds(kin, pad, has_visibility=True, ranks=2)[0] == [
        "ego", "vehicle rank 1 | visibility < 0.5", "vehicle rank 2 | visibility >= 0.5",
        "vehicle rank >2 | visibility >= 0.5", "padding"]


def test_logits_are_sb3s_and_saliency_matches_a_finite_difference(model):
    import torch

    policy = model.policy
    inputs = synthetic_inputs(model.observation_space, present=(4, 9), seed=1)
    actions, grad = bh.road_saliency(policy, inputs)
    obs, _ = policy.obs_to_tensor({k: np.stack([x[k] for x in inputs]) for k in inputs[0]})
    with torch.no_grad():
        logits = bh.action_logits(policy, obs)
        sb3 = policy.get_distribution(obs).distribution.logits  # normalised: log-softmax of the raw logits
    np.testing.assert_allclose(torch.log_softmax(logits, 1).numpy(), sb3.numpy(), atol=1e-6)
    for i, x in enumerate(inputs):
        assert actions[i] == int(model.predict(x, deterministic=True)[0])
    assert grad.shape == (2, 1, 20, 4) and np.abs(grad).max() > 0
    # float64 central differences of the chosen logit, on a float64 copy of the same actor
    p64 = copy.deepcopy(policy).double()

    def chosen(i, road):
        with torch.no_grad():
            o = {"kinematics": torch.as_tensor(inputs[i]["kinematics"][None], dtype=torch.float64),
                 "road_visibility": torch.as_tensor(road[None], dtype=torch.float64)}
            f = p64.pi_features_extractor(o)
            return float(p64.action_net(p64.mlp_extractor.forward_actor(f))[0, actions[i]])

    rng = np.random.default_rng(2)
    eps = 1e-6
    for i in range(2):
        base = inputs[i]["road_visibility"].astype(np.float64)
        for _ in range(8):
            idx = (0, int(rng.integers(20)), int(rng.integers(4)))
            up, dn = base.copy(), base.copy()
            up[idx] += eps
            dn[idx] -= eps
            fd = (chosen(i, up) - chosen(i, dn)) / (2 * eps)
            assert grad[i][idx] == pytest.approx(fd, rel=1e-3, abs=1e-5 * np.abs(grad[i]).max())


def test_saliency_summary_aggregates_the_gradients(model):
    inputs = synthetic_inputs(model.observation_space, present=(4, 9), seed=1)
    _, g = bh.road_saliency(model.policy, inputs)
    lanes = [f"lane{k}" for k in range(18)]
    s = bh.saliency_summary(model.policy, inputs, lanes, top=3)
    table = np.abs(g[:, 0]).mean(axis=0)
    np.testing.assert_allclose(s["table"], table)
    assert list(s["by_column"]) == ["present", "distance", "hidden_downstream", "hidden_upstream"]
    np.testing.assert_allclose(list(s["by_column"].values()), table.sum(axis=0))
    best = np.argsort(-table.sum(axis=1))[:3]
    assert [t["row"] for t in s["top_lanes"]] == best.tolist()
    assert s["lanes"][18:] == ["(no lane 18)", "(no lane 19)"]


def test_attention_of_a_stacked_box_policy():
    """A column arm's policy (a Box, no road block) with a 2-frame stack: tokens are frame-major, the older
    frame's ego row is an "ego" token too, and there is no road saliency."""
    import gymnasium as gym
    import torch
    from stable_baselines3.common.policies import ActorCriticPolicy

    from agents.ppo.attention import policy_kwargs

    torch.manual_seed(0)
    space = gym.spaces.Box(-1, 1, (2, 4, 3), np.float32)
    policy = ActorCriticPolicy(space, gym.spaces.Discrete(3), lambda _: 1e-3,
                               **policy_kwargs("ego-attention", (8,), 8, 2))
    obs = np.zeros((2, 4, 3), np.float32)
    obs[:, :3] = np.random.default_rng(0).uniform(0.1, 1, (2, 3, 3))  # 3 rows in each frame, 1 padding
    obs[0, 2, -1] = 0.2  # the older frame's rank-2 vehicle is barely visible
    w, pad = bh.attention_weights(policy, [obs])
    assert w.shape == (1, 8) and pad[0].tolist() == [False, False, False, True] * 2
    np.testing.assert_allclose(w.sum(), 1.0, atol=1e-6)
    kinds = bh.token_kinds(obs[None], pad, has_visibility=True)[0]
    assert kinds == ["ego", "vehicle rank 1 | visibility >= 0.5", "vehicle rank 2 | visibility < 0.5", "padding",
                     "ego", "vehicle rank 1 | visibility >= 0.5", "vehicle rank 2 | visibility >= 0.5", "padding"]
    s = bh.attention_summary(policy, [obs], has_visibility=True)
    assert s["mean"]["ego"] == pytest.approx(w[0, 0] + w[0, 4])
    assert sum(s["by_visibility"].values()) == pytest.approx(1 - s["mean"]["ego"])
    assert s["by_visibility"]["visibility < 0.5"] == pytest.approx(w[0, 2])
    with pytest.raises(ValueError, match="road saliency needs a road-visibility arm's Dict observation"):
        bh.road_saliency(policy, [obs])


def test_an_mlp_policy_has_no_attention():
    import gymnasium as gym
    from stable_baselines3.common.policies import ActorCriticPolicy

    space = gym.spaces.Box(-1, 1, (1, 3, 2), np.float32)
    policy = ActorCriticPolicy(space, gym.spaces.Discrete(3), lambda _: 1e-3)
    with pytest.raises(ValueError, match="features extractor is FlattenExtractor, not ego-attention"):
        bh.ego_attention(policy)


# ------------------------------------------------------------------------------------------ the env
@pytest.fixture(scope="module")
def env(model):
    from agents.ppo import PPORun, make_train_env

    e = make_train_env(PPORun.load(FIXTURE).config, monitor=False)
    yield e
    e.close()


def test_zone_distance_falls_by_the_distance_driven(model, env):
    import envs

    t = bh.rollout(model, env, BEHAVIOUR_SEED_BASE, "ppo", other=model, keep_inputs=True)
    assert t.dt == 1.0 and len(t.speed) == len(t.distance) == len(t.actions) + 1 == len(t.inputs) + 1
    assert t.other_actions == t.actions and t.disagreements == []
    assert t.outcome in ("crash", "arrival", "timeout")
    d, v = np.array(t.distance), np.array(t.speed)
    a = t.approach()
    assert a.entry is not None and d[0] > 0 and (d[: a.entry] > 0).all()
    # one policy period at about constant speed: the distance falls by the trapezoid of the speeds
    driven = -np.diff(d)[: a.entry]
    np.testing.assert_allclose(driven, 0.5 * (v[:-1] + v[1:])[: a.entry] * t.dt, rtol=0.05)
    # at the reset the ego is on an approach lane, and the zone starts just past its end (the stop line)
    env.reset(seed=BEHAVIOUR_SEED_BASE)
    u = env.unwrapped
    ego = u.vehicle
    assert envs.scenario_facts(env).is_approach(ego.lane_index)
    to_stop_line = ego.lane.length - ego.lane.local_coordinates(ego.position)[0]
    zone = bh.ZoneTracker(u)
    assert d[0] == zone.distance() and 0 < zone.distance() - to_stop_line < 5
    assert zone.zone_lane is not None and not envs.scenario_facts(env).is_approach(zone.zone_lane)


def test_missing_clone_is_one_line(tmp_path):
    with pytest.raises(ValueError, match=r"ppo_0.zip: no such clone model \(the run was not warm-started"):
        bh.compare_behaviour(FIXTURE, [BEHAVIOUR_SEED_BASE])
    with pytest.raises(ValueError, match="model must be 'auto', 'best' or 'final', got 'newest'"):
        bh.compare_behaviour(FIXTURE, [BEHAVIOUR_SEED_BASE], model="newest")


@pytest.mark.slow
def test_the_default_clone_is_the_runs_checkpoint_0(tmp_path, model):
    """Slow (two models, an env, two episodes: ~5 s at load 3); the fast twin is test_missing_clone_is_one_line."""
    import shutil

    run = tmp_path / FIXTURE.name
    shutil.copytree(FIXTURE, run)
    (run / "checkpoints").mkdir()
    shutil.copy(run / "model.zip", run / "checkpoints" / "ppo_0.zip")  # the same policy: the same episode
    b = bh.compare_behaviour(run, [BEHAVIOUR_SEED_BASE])
    assert b.models == {"ppo": str(run / "model.zip"), "clone": str(run / "checkpoints" / "ppo_0.zip")}
    (row,) = b.rows()
    assert row["clone"] == row["ppo"] and row["clone_outcome"] == row["ppo_outcome"]
    assert row["ppo_disagreements"] == row["clone_disagreements"] == 0
    assert b.ppo[0].speed == b.clone[0].speed and b.ppo[0].distance == b.clone[0].distance
    rows = model.observation_space["road_visibility"].shape[1]
    assert len(b.lane_names) == len(set(b.lane_names)) == rows and b.lane_names[0] == "o0->ir0:0"
    assert b.kinematics_columns == ["presence", "x", "y", "vx", "vy", "cos_h", "sin_h"]  # no visibility column


# ------------------------------------------------------------------------------------------ outputs
def hand_built() -> Behaviour:
    def trace(policy, seed, speed, distance, actions, other, outcome):
        return EpisodeTrace(policy, seed, speed, distance, actions, other, outcome, 1.0)

    ppo = [trace("ppo", 7, [9, 0.1, 9, 9], [20, 12, 4, -5], [0, 2, 2], [2, 2, 2], "arrival"),
           trace("ppo", 8, [9, 9, 9], [10, 1, -8], [2, 2], [2, 1], "crash")]
    clone = [trace("clone", 7, [9, 9, 9], [20, 11, -2], [2, 2], [0, 2], "crash"),
             trace("clone", 8, [9, 0, 0], [10, 3, 3], [0, 0], [0, 0], "timeout")]
    return Behaviour(Path("runs/x"), {"ppo": "runs/x/best.zip", "clone": "c.zip"}, ApproachThresholds(), ppo, clone,
                     [], ["presence", "x"])


def test_rows_and_outputs_of_a_hand_built_comparison(tmp_path):
    b = hand_built()
    rows = b.rows()
    assert [(r["seed"], r["clone"], r["ppo"], r["clone_outcome"], r["ppo_outcome"]) for r in rows] == [
        (7, "go", "wait", "crash", "arrival"), (8, "never", "go", "timeout", "crash")]
    assert rows[0]["ppo_disagreements"] == 1 and rows[1]["ppo_disagreements"] == 1 and rows[0]["ppo_entry_step"] == 3
    assert b.crosstab()["go"]["wait"] == 1 and b.crosstab()["never"]["go"] == 1
    paths = bh.write_behaviour(b, tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["behaviour.json", "behaviour.md", "episodes.csv",
                                                          "steps.csv"]
    with paths["episodes"].open() as f:
        got = list(csv.DictReader(f))
    assert [(r["seed"], r["clone"], r["ppo"], r["clone_entry_step"]) for r in got] == [("7", "go", "wait", "2"),
                                                                                      ("8", "never", "go", "")]
    with paths["steps"].open() as f:
        steps = list(csv.DictReader(f))
    assert len(steps) == 4 + 3 + 3 + 3 and steps[3] == {"policy": "ppo", "seed": "7", "state": "3", "speed": "9",
                                                       "zone_distance": "-5", "action": "", "other_action": ""}
    data = json.loads(paths["json"].read_text())
    assert data["seeds"] == [7, 8] and data["thresholds"]["creep_s"] == 3.0
    assert data["summaries"]["disagree"] == {"steps": 0} and data["rows"] == rows
    md = paths["markdown"].read_text()
    assert "| 7 | go | wait | crash | arrival | 2 | 3 | 1 / 3 |" in md
    # the kinds either policy shows: go, wait, never (the JSON has all five)
    assert "| clone (rows) x PPO (columns) | go | wait | never | all |" in md
    assert "| go | 0 | 1 | 0 | 1 |" in md and "| never | 1 | 0 | 0 | 1 |" in md and "| all | 1 | 1 | 0 | 2 |" in md
    assert list(data["crosstab"]) == list(APPROACHES)


# ------------------------------------------------------------------------------------------ the script
@pytest.mark.parametrize("args, message", [
    (["--episodes", "0"], "--episodes must be an integer >= 1, got 0"),
    (["--seed-base", "-3"], "--seed-base must be an integer >= 0, got -3"),
    (["--stop-speed", "-1"], "stop_speed must be a number > 0, got -1.0"),
    (["--creep-s", "nan"], "creep_s must be a number > 0, got nan"),
    (["--creep-s", "x"], "argument --creep-s: invalid float value: 'x'"),
    (["--creep-speed", "0.2"], "creep_speed (0.2) must be above stop_speed (0.5)"),
    (["--model", "newest"], "invalid choice: 'newest'"),
    (["--clone", "/nonexistent/c.zip"], "--clone: /nonexistent/c.zip: no such file"),
])
def test_script_refuses_bad_arguments_in_one_line(run_script, tmp_path, args, message):
    code, out, err = run_script("ppo_behaviour.py", "--run", FIXTURE, "--out", tmp_path / "o", *args)
    assert code == 2 and message in err and err.strip().splitlines()[-1].count("error:") == 1, err
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_script_refuses_a_non_empty_out_and_a_non_run(run_script, tmp_path):
    (tmp_path / "kept.csv").write_text("x")
    code, _, err = run_script("ppo_behaviour.py", "--run", FIXTURE, "--out", tmp_path)
    assert code == 2 and f"{tmp_path} is not empty (1 file(s), e.g. kept.csv): pass --force" in err
    assert (tmp_path / "kept.csv").read_text() == "x"
    code, _, err = run_script("ppo_behaviour.py", "--run", tmp_path / "nope", "--out", tmp_path / "o")
    assert code == 2 and f"{tmp_path / 'nope'}: no config.json" in err


@pytest.mark.slow
def test_script_end_to_end_on_the_fixture(run_script, tmp_path, model):
    """Slow twin of the hand-built outputs test: the fixture's policy against a perturbed copy as its clone."""
    import torch

    from agents.ppo import atomic_save

    clone = copy.deepcopy(model)
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for p in clone.policy.parameters():
            p.add_(0.3 * torch.randn(p.shape, generator=g))
    atomic_save(clone, tmp_path / "clone.zip")
    code, out, err = run_script("ppo_behaviour.py", "--run", FIXTURE, "--episodes", 2, "--clone",
                                tmp_path / "clone.zip", "--out", tmp_path / "o")
    assert code == 0, err
    data = json.loads((tmp_path / "o" / "behaviour.json").read_text())
    assert data["seeds"] == [BEHAVIOUR_SEED_BASE, BEHAVIOUR_SEED_BASE + 1]
    assert sum(map(sum, (r.values() for r in data["crosstab"].values()))) == 2
    att = data["summaries"]["before-zone"]["attention_ppo"]
    assert sum(att["mean"].values()) == pytest.approx(1.0)
    assert "saliency_clone" in data["summaries"]["before-zone"]
    assert out.startswith("Run `") and "| clone (rows) x PPO (columns) |" in out
    code, _, err = run_script("ppo_behaviour.py", "--run", FIXTURE, "--episodes", 1, "--clone",
                              tmp_path / "clone.zip", "--out", tmp_path / "o", "--force")
    assert code == 0, err


# ------------------------------------------------------------------------------------------ pooling runs
def _comparison_folder(path: Path, run: str, rows: list[tuple[str, str, str, str]]) -> Path:
    path.mkdir(parents=True)
    (path / "behaviour.json").write_text(json.dumps({"run": run}))
    with (path / "episodes.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["seed", "clone", "ppo", "clone_outcome", "ppo_outcome", "ppo_steps"])
        for i, r in enumerate(rows):
            w.writerow([7_000_000 + i, *r, 10])
    return path


def test_pooled_runs_by_hand(tmp_path):
    from agents import stats
    from agents.ppo.behaviour_pool import pool_behaviour, pool_markdown

    a = _comparison_folder(tmp_path / "a", "runs/x-s0", [("go", "wait", "crash", "arrival"),
                                                         ("go", "go", "crash", "crash"),
                                                         ("wait", "wait", "arrival", "arrival"),
                                                         ("go", "never", "arrival", "timeout")])
    b = _comparison_folder(tmp_path / "b", "runs/x-s1", [("wait", "wait", "arrival", "arrival"),
                                                         ("go", "go", "arrival", "crash")])
    r = pool_behaviour([a, b])
    ra, rb = r["runs"]
    # run a: the clone goes in 3 of 4 and crashes in 2; PPO goes in 1, waits in 2, never reaches the zone in 1
    assert (ra["clone"]["go"], ra["ppo"]["go"], ra["ppo"]["wait"], ra["ppo"]["never"]) == (0.75, 0.25, 0.5, 0.25)
    assert (ra["clone_crash"], ra["ppo_crash"], ra["changed"]) == (0.5, 0.25, 0.5)
    assert (rb["clone_crash"], rb["ppo_crash"], rb["changed"]) == (0.0, 0.5, 0.0)
    crash = r["differences"]["crash"]
    assert crash["values"] == [-0.25, 0.5] and crash["mean"] == pytest.approx(0.125)
    ci = stats.seed_mean_interval([-0.25, 0.5])  # the runs are the unit: two values, not six episodes
    assert (crash["lo"], crash["hi"]) == pytest.approx((ci["lo"], ci["hi"]))
    assert r["crosstab"]["go"] == {"go": 2, "wait": 1, "creep": 0, "never": 1, "none": 0}
    assert r["episodes"] == 6
    md = pool_markdown(r)
    assert "| x-s0 | 4 | 50 / 25 | 75 / 25 | 25 / 50 | 0 / 25 | 50 |" in md
    assert "| crash rate | -25, +50 | +12.5 [" in md and "| all | 2 | 3 | 1 | 6 |" in md


def test_pooling_refuses_bad_folders_naming_file_and_line(tmp_path):
    from agents.ppo.behaviour_pool import pool_behaviour

    good = _comparison_folder(tmp_path / "good", "r0", [("go", "go", "arrival", "arrival")])
    bad = _comparison_folder(tmp_path / "bad", "r1", [("go", "go", "arrival", "arrival"),
                                                      ("go", "stop", "arrival", "arrival")])
    with pytest.raises(ValueError, match=r"bad/episodes.csv, line 3: ppo = 'stop', not one of"):
        pool_behaviour([good, bad])
    with pytest.raises(ValueError, match="give two or more"):
        pool_behaviour([good])
    with pytest.raises(ValueError, match=r"nope/behaviour.json: no such file"):
        pool_behaviour([good, tmp_path / "nope"])


def test_script_pools_folders_and_refuses_run_with_pool(run_script, tmp_path):
    a = _comparison_folder(tmp_path / "a", "runs/x-s0", [("go", "wait", "crash", "arrival")])
    b = _comparison_folder(tmp_path / "b", "runs/x-s1", [("go", "go", "arrival", "arrival")])
    code, out, err = run_script("ppo_behaviour.py", "--pool", a, b, "--out", tmp_path / "p")
    assert code == 0, err
    assert "| crash rate | -100, +0 |" in out and (tmp_path / "p" / "pooled.json").is_file()
    code, _, err = run_script("ppo_behaviour.py", "--pool", a, b, "--run", FIXTURE, "--out", tmp_path / "q")
    assert code == 2 and "give --run (compare a run with its clone) or --pool" in err
    code, _, err = run_script("ppo_behaviour.py", "--pool", a, "--out", tmp_path / "q")
    assert code == 2 and "give two or more" in err
