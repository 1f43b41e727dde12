"""perception="calibrated": misses, noise and track memory as the calibration table says, reproducibly."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from scipy import stats

import envs  # noqa: F401
from envs.calibrated import DEFAULTS, calibrated_perception, load_calibration, parse_calibration
from envs.perception import PerceptionContext
from envs.scene import Scene

VIS_EDGES = [0.0, 0.2, 0.4, 0.6, 0.8, 1.0]
RANGE_EDGES = [0.0, 50.0, 120.0]


def table(rows):
    """A (5 visibility x 2 range) table from one value per visibility bin."""
    return [[float(r), float(r)] for r in rows]


def write_calibration(path, recall, pos=(0.8, 0.6, 0.4, 0.2, 0.1), head=(0.2, 0.1, 0.05, 0.02, 0.01)):
    data = {
        "version": 1,
        "visibility_edges": VIS_EDGES,
        "range_edges_m": RANGE_EDGES,
        "recall": table(recall),
        "position_sigma_m": table(pos),
        "heading_sigma_rad": table(head),
        "visibility_sigma": table((0.1, 0.1, 0.1, 0.1, 0.05)),
        "visibility_bias": table((0.0,) * 5),
    }
    path.write_text(json.dumps(data))
    return str(path)


@pytest.fixture(scope="module")
def base_env():
    env = gym.make("simvis/highway-fast-v0")
    env.reset(seed=0)
    return env.unwrapped


def grid_scene(visibilities):
    """Boxes on a line ahead, 30 m out (first range bin), one per given true visibility."""
    n = len(visibilities)
    boxes = np.zeros((n, 7))
    boxes[:, 0] = 30.0
    boxes[:, 1] = np.linspace(-20, 20, n)
    boxes[:, 2:6] = (0.75, 4.5, 1.9, 1.5)
    return Scene(boxes, np.arange(1, n + 1), np.array(["car"] * n), np.zeros((0, 7)))


def context(env, scene, vis, cfg, rng, memory, t):
    n = len(scene.boxes)
    return PerceptionContext(
        env=env,
        scene=scene,
        visibility=np.asarray(vis, float),
        in_range=np.ones(n, bool),
        origin=np.array([0, 0, 1.8]),
        min_visibility=0.1,
        config=cfg,
        velocity=np.tile([20.0, 0.0], (n, 1)),
        time=t,
        dt=1.0,
        rng=rng,
        memory=memory,
    )


def test_detection_rate_rises_with_visibility_as_the_table_says(base_env, tmp_path):
    recall = (0.2, 0.4, 0.6, 0.8, 0.95)
    cfg = {**DEFAULTS, "calibration": write_calibration(tmp_path / "c.json", recall), "track_memory_s": 0.0}
    vis = np.repeat([0.1, 0.3, 0.5, 0.7, 0.9], 40)
    scene = grid_scene(vis)
    rng, memory = np.random.default_rng(1), {}
    hits = np.zeros(len(vis))
    frames = 60
    for t in range(frames):
        out = calibrated_perception(context(base_env, scene, vis, cfg, rng, memory, float(t)))
        hits += out.listed
    rates = [hits[vis == v].sum() / (40 * frames) for v in (0.1, 0.3, 0.5, 0.7, 0.9)]
    assert np.all(np.diff(rates) > 0)
    for rate, p in zip(rates, recall):  # each bin's rate is the table's recall (exact binomial test)
        assert stats.binomtest(round(rate * 40 * frames), 40 * frames, p).pvalue > 1e-4


def test_nothing_visible_is_never_detected(base_env, tmp_path):
    cfg = {**DEFAULTS, "calibration": write_calibration(tmp_path / "c.json", (1, 1, 1, 1, 1))}
    scene = grid_scene(np.zeros(20))
    out = calibrated_perception(context(base_env, scene, np.zeros(20), cfg, np.random.default_rng(0), {}, 0.0))
    assert not out.listed.any()


def test_noise_falls_with_visibility_and_is_correlated_in_time(base_env, tmp_path):
    pos = (0.8, 0.6, 0.4, 0.2, 0.1)
    cfg = {
        **DEFAULTS,
        "calibration": write_calibration(tmp_path / "c.json", (1, 1, 1, 1, 1), pos=pos),
        "noise_correlation_s": 3.0,
    }
    vis = np.repeat([0.1, 0.3, 0.5, 0.7, 0.9], 30)
    scene = grid_scene(vis)
    rng, memory = np.random.default_rng(2), {}
    errs = []
    for t in range(80):
        out = calibrated_perception(context(base_env, scene, vis, cfg, rng, memory, float(t)))
        errs.append(out.boxes[:, 0] - scene.boxes[:, 0])
    errs = np.array(errs)  # (frames, objects)
    sd = [errs[:, vis == v].std() for v in (0.1, 0.3, 0.5, 0.7, 0.9)]
    assert np.all(np.diff(sd) < 0)
    np.testing.assert_allclose(sd, pos, rtol=0.25)  # 2400 correlated samples per bin
    lag1 = np.mean([np.corrcoef(errs[:-1, j], errs[1:, j])[0, 1] for j in range(errs.shape[1])])
    assert lag1 == pytest.approx(np.exp(-1 / 3.0), abs=0.1)  # AR(1) with a 3 s correlation time, 1 s frames


def test_track_memory_keeps_a_vanished_object_for_track_memory_s_and_no_longer(base_env, tmp_path):
    cfg = {**DEFAULTS, "calibration": write_calibration(tmp_path / "c.json", (1, 1, 1, 1, 1)), "track_memory_s": 1.5}
    scene = grid_scene([1.0])
    rng, memory = np.random.default_rng(0), {}
    listed, xs, vis_out = [], [], []
    dt = 0.5
    for k in range(10):
        t = k * dt
        v = [1.0] if t < 1.0 else [0.0]  # seen at t = 0, 0.5; hidden from t = 1.0
        out = calibrated_perception(context(base_env, scene, v, cfg, rng, memory, t))
        listed.append(bool(out.listed[0]))
        xs.append(out.boxes[0, 0])
        vis_out.append(out.visibility[0])
    # last seen at 0.5 s: listed through 0.5 + 1.5 = 2.0 s, gone from 2.5 s
    assert listed == [True, True, True, True, True, False, False, False, False, False]
    # coasting at the perceived velocity (~20 m/s in the ego frame of a static box): the prediction moves on
    assert xs[2] - xs[1] == pytest.approx(20 * dt, abs=1.0)
    assert vis_out[2:5] == [0.0, 0.0, 0.0]


def test_same_seed_same_misses_and_errors():
    def run(seed):
        env = gym.make("simvis/highway-fast-v0", config={"perception": "calibrated"})
        _, info = env.reset(seed=seed)
        out = []
        for _ in range(8):
            _, _, term, trunc, info = env.step(1)
            v = info["vehicles"]
            out.append((v["id"].copy(), v["listed"].copy(), v["perceived_x"].copy()))
            if term or trunc:
                break
        return out

    a, b, c = run(5), run(5), run(6)
    for (ia, la, xa), (ib, lb, xb) in zip(a, b):
        np.testing.assert_array_equal(ia, ib)
        np.testing.assert_array_equal(la, lb)
        np.testing.assert_array_equal(xa, xb)
    assert any(not np.array_equal(xa, xc, equal_nan=True) for (_, _, xa), (_, _, xc) in zip(a, c))


def test_rebuilding_the_state_within_a_step_does_not_advance_the_noise():
    env = gym.make("simvis/highway-fast-v0", config={"perception": "calibrated"})
    env.reset(seed=1)
    u = env.unwrapped
    first = u.simvis_state()
    u.simvis_refresh()  # drops the cache: the same step is perceived again
    again = u.simvis_state()
    assert again is not first
    np.testing.assert_array_equal(first.listed, again.listed)
    np.testing.assert_array_equal(first.perceived_boxes, again.perceived_boxes)


def test_observation_carries_perceived_positions_info_the_true_ones():
    env = gym.make(
        "simvis/highway-fast-v0",
        config={"perception": "calibrated", "observation": {"type": "Kinematics", "absolute": True, "normalize": False}},
    )
    obs, info = env.reset(seed=2)
    u = env.unwrapped
    v = info["vehicles"]
    rows = v["obs_row"] >= 0
    assert rows.any()
    st = u.simvis_state()
    for oid, r in zip(v["id"][rows], v["obs_row"][rows]):
        k = st.index[int(oid)]
        np.testing.assert_allclose(obs[r, 1:3], st.perceived_position_world[k], atol=1e-3)  # x, y columns
        assert not np.allclose(st.perceived_position_world[k], st.objects[k].position, atol=1e-6)


def test_bad_config_is_refused_at_make_time(tmp_path):
    with pytest.raises(ValueError, match="track_memory_s"):
        gym.make("simvis/highway-fast-v0", config={"perception": "calibrated", "perception_config": {"track_memory_s": -1}})
    with pytest.raises(ValueError, match="does not exist"):
        gym.make(
            "simvis/highway-fast-v0",
            config={"perception": "calibrated", "perception_config": {"calibration": str(tmp_path / "none.json")}},
        )
    bad = tmp_path / "bad.json"
    bad.write_text('{"visibility_edges": [0, 1],\n "range_edges_m": [0, 1], oops}')
    with pytest.raises(ValueError, match=r"bad.json.*line 2"):
        load_calibration(bad)
    with pytest.raises(ValueError, match="'recall' row 0 column 0 is 1.5"):
        parse_calibration(
            {"visibility_edges": [0, 1], "range_edges_m": [0, 1], "recall": [[1.5]], "position_sigma_m": [[0]],
             "heading_sigma_rad": [[0]], "visibility_sigma": [[0]], "visibility_bias": [[0]]}
        )


def test_shipped_calibration_loads():
    cal = load_calibration()
    assert cal.recall.shape == (len(cal.visibility_edges) - 1, len(cal.range_edges_m) - 1)
