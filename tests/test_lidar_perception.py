"""Tests of the closed-loop ``perception="detector"`` mode (envs/detector_perception.py)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import envs
import envs.detector_perception as dp
from simvis.detect import Detector
from simvis.detect.config import DetectorConfig

TINY = dict(
    point_range=(-25.6, -12.8, -1.0, 25.6, 12.8, 4.0),
    pillar_size=(0.4, 0.4),
    vfe_channels=16,
    backbone_layers=(1, 1, 1),
    backbone_channels=(16, 24, 32),
    upsample_channels=(16, 16, 16),
    head_channels=24,
    head_hidden=16,
)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    path = tmp_path_factory.mktemp("det") / "tiny.pt"
    Detector(DetectorConfig(**TINY, score_threshold=0.0, top_k=30)).save(path)
    return path


def test_match_detections_greedy_by_score_within_distance():
    scene = np.array(
        [
            [10.0, 0.0, 0.8, 4.5, 2.0, 1.6, 0.0],
            [20.0, 3.5, 0.8, 4.5, 2.0, 1.6, 0.0],
            [40.0, 0.0, 0.8, 4.5, 2.0, 1.6, 0],
        ]
    )
    det = np.array(
        [
            [10.5, 0.2, 0.8, 4.5, 2.0, 1.6, 0.0],  # row 0
            [19.0, 3.5, 0.8, 4.5, 2.0, 1.6, 0.0],  # row 1
            [40.0, 0.0, 0.8, 4.5, 2.0, 1.6, 0.0],  # row 2, not a candidate (out of range)
            [60.0, 0.0, 0.8, 4.5, 2.0, 1.6, 0.0],  # a ghost
            [10.2, 0.0, 0.8, 4.5, 2.0, 1.6, 0.0],  # a duplicate of row 0 with a lower score
            [20.0, 3.0, 0.8, 4.5, 2.0, 1.6, 0.0],  # row 1, but below the score threshold
        ]
    )
    scores = np.array([0.9, 0.5, 0.95, 0.8, 0.4, 0.1])
    vis = np.array([0.7, 0.2, 0.9, 0.5, 0.3, 1.2])
    listed, v = dp.match_detections(
        det, scores, vis, scene, np.array([True, True, False]), score_threshold=0.3, match_distance=2.0
    )
    np.testing.assert_array_equal(listed, [True, True, False])
    np.testing.assert_allclose(v, [0.7, 0.2, 0.0])
    # the duplicate takes row 0 if it scores higher, and the other then matches nothing
    scores2 = scores.copy()
    scores2[4] = 0.99
    _, v2 = dp.match_detections(
        det, scores2, vis, scene, np.ones(3, bool), score_threshold=0.3, match_distance=2.0
    )
    np.testing.assert_allclose(v2, [0.3, 0.2, 0.9])
    # nothing above the threshold: nothing listed
    listed3, _ = dp.match_detections(
        det, scores, vis, scene, np.ones(3, bool), score_threshold=1.0, match_distance=2.0
    )
    assert not listed3.any()


def _make(checkpoint, **pc):
    return gym.make(
        "simvis/highway-fast-v0",
        config={"perception": "detector", "perception_config": {"checkpoint": str(checkpoint), **pc}},
    )


def test_detector_mode_runs_in_the_loop_and_is_reproducible(checkpoint):
    env_a, env_b = _make(checkpoint, score_threshold=0.0), _make(checkpoint, score_threshold=0.0)
    obs_a, _ = env_a.reset(seed=3)
    obs_b, _ = env_b.reset(seed=3)
    np.testing.assert_array_equal(obs_a, obs_b)
    for _ in range(3):
        obs_a, _, term_a, trunc_a, info_a = env_a.step(1)
        obs_b, _, _, _, _ = env_b.step(1)
        assert env_a.observation_space.contains(obs_a)
        np.testing.assert_array_equal(obs_a, obs_b)
        vis_col = obs_a[1:, -1]
        assert ((vis_col >= 0) & (vis_col <= 1)).all()
        if term_a or trunc_a:
            break
    env_a.close()
    env_b.close()


def test_detector_mode_lists_what_the_detector_finds(checkpoint, monkeypatch):
    """With a detector that returns the true boxes of objects it has points on (visibility 0.25), the listed
    objects are exactly those and the observation's visibility column carries the detector's 0.25."""
    env = _make(checkpoint, score_threshold=0.5, noise=False)
    det = dp.load_detector(checkpoint)
    seen_points = []

    def fake_predict(points, visibility="auto"):
        scene = envs.scene_boxes(env)
        from simvis.boxes import points_in_boxes

        hit = points_in_boxes(points, scene.boxes + np.array([0, 0, 0, 0.01, 0.01, 0.01, 0])).any(1)
        seen_points.append((len(points), hit))
        n = int(hit.sum())
        return {
            "boxes": scene.boxes[hit] + np.array([0.3, -0.2, 0, 0, 0, 0, 0]),
            "labels": np.zeros(n, np.int64),
            "scores": np.full(n, 0.9),
            "visibility": np.full(n, 0.25),
        }

    monkeypatch.setattr(det, "predict", fake_predict)
    obs, _ = env.reset(seed=1)
    obs, *_ = env.step(1)
    state = env.unwrapped.simvis_state()
    n_points, hit = seen_points[-1]
    assert n_points > 10_000  # a real scan went in
    listed = state.listed
    assert listed.any() and not listed.all()  # some objects are hidden from the lidar (or out of range)
    # listed: exactly the objects the scan hit (the fake detector's boxes) that are in range
    np.testing.assert_array_equal(listed, hit & state.in_range)
    np.testing.assert_allclose(state.perceived[listed], 0.25)
    present = obs[1:, 0] > 0
    np.testing.assert_allclose(obs[1:, -1][present], 0.25)
    env.close()


def test_detector_mode_config_errors(checkpoint, tmp_path, monkeypatch):
    import envs.detector_perception as dp

    # without a checkpoint the shipped model is used; if it is missing the error says so
    monkeypatch.setattr(dp, "SHIPPED_MODEL", tmp_path / "no-model.pt")
    with pytest.raises(ValueError, match="shipped model"):
        gym.make("simvis/highway-fast-v0", config={"perception": "detector"}).reset(seed=0)
    with pytest.raises(ValueError, match="no such file"):
        _make(tmp_path / "missing.pt").reset(seed=0)
    with pytest.raises(ValueError, match="pattern"):
        _make(checkpoint, pattern="hdl128").reset(seed=0)
    with pytest.raises(ValueError, match="score_threshold"):
        _make(checkpoint, score_threshold=-1).reset(seed=0)
    with pytest.raises(ValueError, match="unknown key"):
        _make(checkpoint, bogus=1)
