"""The residual visibility head (simvis.detect.residual): features, the zero residual, learning a planted
correction, training samples (matching, jitter), persistence, the comparison with the baselines."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import simvis
from simvis.detect import DetectorConfig
from simvis.detect.baselines import algorithm_on_detections
from simvis.detect.residual import (
    POINT_KINDS,
    ResidualConfig,
    ResidualHead,
    clear_in_front,
    compare_estimates,
    detection_features,
    feature_names,
    fit,
    jittered_frame,
    match_detections,
    sector_counts,
    training_samples,
)

ORIGIN = (0.0, 0.0, 1.8)
CFG = DetectorConfig()
ROOT = Path(__file__).resolve().parents[1]


def car(x, y=0.0, heading=0.0):
    return [x, y, 0.8, 4.5, 1.9, 1.6, heading]


def face_points(box, n=40, rng=None):
    """Points on the face of ``box`` (heading 0, ahead of the sensor) that faces the sensor."""
    rng = rng or np.random.default_rng(0)
    x0 = box[0] - box[3] / 2
    y = rng.uniform(box[1] - box[4] / 2 + 0.05, box[1] + box[4] / 2 - 0.05, n)
    z = rng.uniform(0.3, box[2] + box[5] / 2 - 0.05, n)
    return np.column_stack([np.full(n, x0 + 0.02), y, z])


def wall_points(x, y0, y1, n=60, rng=None, z=(0.3, 3.0)):
    """A wall of points across the line of sight at distance x, spanning y0..y1 and heights z."""
    rng = rng or np.random.default_rng(1)
    return np.column_stack([np.full(n, x), rng.uniform(y0, y1, n), rng.uniform(*z, n)])


def test_sector_counts_hand_worked_kinds():
    target, front_car = np.array([car(30.0)]), np.array([car(15.0)])
    cfg = ResidualConfig(azimuth_bins=4)
    pts = np.vstack([face_points(target[0], 10), face_points(front_car[0], 7), wall_points(10.0, -0.3, 0.3, 5, z=(1.2, 1.7)),
                     [[60.0, 0.0, 1.0]], [[30.0, 0.0, 0.05]]])  # behind the target, and a ground point
    c = sector_counts(pts, target, front_car, ORIGIN, cfg)
    assert c.shape == (1, 4, 2, len(POINT_KINDS))
    # returns 10, the front car's points explained (those of its 7 inside the target's elevation window), the
    # wall's 5 (all at heights the target's window sees from 10 m) unexplained, one point behind; ground ignored
    totals = c.sum(axis=(0, 1, 2))
    assert totals[0] == 10 and totals[3] == 1
    assert totals[2] == 5
    assert 0 < totals[1] <= 7
    # without the front car among the occluders, its points are unexplained
    c2 = sector_counts(pts, target, np.zeros((0, 7)), ORIGIN, cfg)
    assert c2.sum(axis=(0, 1, 2))[2] == totals[1] + totals[2]
    assert c2.sum(axis=(0, 1, 2))[1] == 0


def test_feature_shapes_and_names():
    boxes = np.array([car(20.0), car(35.0, 3.5), car(50.0, -3.5)])
    pts = np.vstack([face_points(b) for b in boxes])
    alg = simvis.visibility(boxes, ORIGIN)
    for rc in (ResidualConfig(), ResidualConfig(azimuth_bins=3)):
        x = detection_features(pts, boxes, [0, 0, 1], [0.9, 0.8, 0.7], alg, [0.9, 0.8, 0.7], ORIGIN, CFG, rc)
        assert x.shape == (3, len(feature_names(CFG, rc))) and x.dtype == np.float32
        assert np.isfinite(x).all()
    empty = detection_features(pts, np.zeros((0, 7)), [], [], [], None, ORIGIN, CFG, ResidualConfig())
    assert empty.shape == (0, len(feature_names(CFG, ResidualConfig())))


def test_zero_residual_reproduces_the_algorithm_exactly():
    """An untrained head (last layer zero) gives the exact algorithm on the kept detections, bit for bit, and
    leaves the other detections at the head's value."""
    boxes = np.array([car(20.0), car(30.0, 0.4), car(45.0, 3.6), car(20.3, 0.1), car(60.0, -3.5)])
    pred = {"boxes": boxes, "labels": np.array([0, 0, 1, 0, 2]), "scores": np.array([0.9, 0.8, 0.7, 0.6, 0.2]),
            "visibility": np.array([0.11, 0.22, 0.33, 0.44, 0.55])}
    pts = np.vstack([face_points(b) for b in boxes])
    res = ResidualHead(CFG)
    out = res.refine(pts, pred)
    ref = algorithm_on_detections(pred, 0.3, CFG.sensor_origin)  # independent: NMS drops the duplicate (4th)
    kept = res.selected(pred)
    assert sorted(kept.tolist()) == [0, 1, 2]
    for k in np.flatnonzero(np.isin(np.arange(5), kept)):
        j = np.flatnonzero(np.all(ref["boxes"] == boxes[k], axis=1))[0]
        assert out[k] == ref["visibility"][j]
    assert out[3] == 0.44 and out[4] == 0.55
    # occlusion is real here: the second car is partly hidden by the first
    assert out[1] < 1.0
    assert res.refine(pts, {k: v[:0] for k, v in pred.items()}).shape == (0,)


def _planted_frame(rng, wall: bool):
    """A car ahead at a random range; with ``wall``, a wall of points (an unlabelled occluder) in front of its
    left half. The detector found the car; the truth is 0.5 with the wall, else 1.0 (the planted correction)."""
    x = rng.uniform(15, 40)
    b = np.array([car(x, rng.uniform(-1, 1))])
    pts = face_points(b[0], 30, rng)
    if wall:
        pts = pts[pts[:, 1] < b[0, 1]]  # the wall hides the returns of the left half
        pts = np.vstack([pts, wall_points(x / 2, b[0, 1] * 0.5, (b[0, 1] + 0.95) * 0.5, 40, rng)])
    gt = {"boxes": b, "labels": np.array([0]), "visibility": np.array([0.5 if wall else 1.0]),
          "ignore": np.array([False])}
    pred = {"boxes": b + rng.normal(0, 0.05, b.shape) * [1, 1, 0, 0, 0, 0, 0], "labels": np.array([0]),
            "scores": np.array([0.9]), "visibility": np.array([0.9])}
    return pts, pred, gt


def _planted_set(seed, n):
    rng = np.random.default_rng(seed)
    return [_planted_frame(rng, bool(i % 2)) for i in range(n)]


def _samples(head, frames, jitter=False):
    return training_samples(head, [f[0] for f in frames], [f[1] for f in frames], [f[2] for f in frames],
                            [np.zeros((0, 7))] * len(frames), [ORIGIN] * len(frames), list(range(len(frames))),
                            jitter=jitter)


def test_learns_a_planted_correction(one_torch_thread):  # tiny nets train faster on one thread than on two
    head = ResidualHead(CFG, ResidualConfig(hidden=(32,)))
    train, val = _samples(head, _planted_set(0, 60)), _samples(head, _planted_set(1, 20))
    assert len(train["truth"]) == 60 and not train["jitter_added"]
    before = np.abs(head.predict_features(val["x"], val["algorithm"]) - val["truth"]).mean()
    assert before == pytest.approx(0.25)  # the algorithm alone: 1.0 everywhere, truth 0.5 on half
    fit(head, train, val, steps=150, batch_size=64, lr=1e-2, eval_every=50)
    test = _planted_set(2, 20)
    out = np.array([head.refine(p, pr)[0] for p, pr, _ in test])
    truth = np.array([g["visibility"][0] for *_, g in test])
    assert np.abs(out - truth).mean() < 0.05


def _constant_head(value, **config):
    """A head whose net outputs ``value`` for every detection (last layer: zero weights, bias ``value``)."""
    head = ResidualHead(CFG, ResidualConfig(**config))
    with torch.no_grad():
        head.net.mlp[-1].bias.fill_(value)
    return head


def test_keep_clear_keeps_the_algorithm_only_with_nothing_in_front():
    """The gate by hand: a lone car (algorithm 1, only its own returns) keeps exactly 1; a car behind an
    unlabelled wall of points (algorithm 1, unexplained points in front), and a car partly behind a detected car
    (algorithm < 1), get the correction."""
    lone = np.array([car(25.0)])
    walled = np.array([car(30.0, 0.3)])
    pair = np.array([car(15.0), car(30.0, 0.6)])
    cases = {
        "lone": (face_points(lone[0]), lone),
        "walled": (np.vstack([face_points(walled[0]), wall_points(12.0, -0.2, 0.6, 40)]), walled),
        "pair": (np.vstack([face_points(b) for b in pair]), pair),
    }
    gated, plain = _constant_head(-0.3, keep_clear=True), _constant_head(-0.3)
    for name, (pts, boxes) in cases.items():
        n = len(boxes)
        pred = {"boxes": boxes, "labels": np.zeros(n, int), "scores": np.full(n, 0.9), "visibility": np.full(n, 0.5)}
        alg = simvis.visibility(boxes, ORIGIN)
        g, p = gated.refine(pts, pred), plain.refine(pts, pred)
        assert p == pytest.approx(np.clip(alg - 0.3, 0, 1)), name  # the correction applies everywhere ungated
        if name == "lone":
            assert g[0] == 1.0 and alg[0] == 1.0
        else:
            assert g[-1] == pytest.approx(p[-1]) and g[-1] < alg[-1], name
    assert simvis.visibility(pair, ORIGIN)[1] < 1.0  # the pair's far car really is partly hidden


def test_keep_clear_fits_only_what_the_gate_leaves(one_torch_thread):
    """With the gate the clear frames (truth 1) are not training samples and predict exactly 1; the walled ones
    (truth 0.5) are learned as without it."""
    head = ResidualHead(CFG, ResidualConfig(hidden=(32,), keep_clear=True))
    train, val = _samples(head, _planted_set(0, 60)), _samples(head, _planted_set(1, 20))
    names = feature_names(CFG, head.config)
    clear = clear_in_front(train["x"], train["algorithm"], names)
    assert clear.sum() == 30 and np.all(train["truth"][clear] == 1.0)  # every frame without the wall
    fit(head, train, val, steps=150, batch_size=64, lr=1e-2, eval_every=50)
    assert head.net.mean.numpy() == pytest.approx(train["x"][~clear].mean(0), abs=1e-5)  # fitted on the rest
    test = _planted_set(2, 20)
    out = np.array([head.refine(p, pr)[0] for p, pr, _ in test])
    truth = np.array([g["visibility"][0] for *_, g in test])
    assert np.all(out[truth == 1.0] == 1.0)
    assert np.abs(out - truth).mean() < 0.05


def test_training_samples_match_and_jitter():
    head = ResidualHead(CFG, ResidualConfig(min_matches=10, jitter_copies=2))
    frames = _planted_set(3, 3)
    # a false positive far from any object: never a training sample
    pts, pred, gt = frames[0]
    frames[0] = (pts, {k: np.concatenate([v, v[:1]]) for k, v in pred.items()}, gt)
    frames[0][1]["boxes"][1] = car(10.0, -6.0)
    auto = _samples(head, frames, jitter=None)
    assert auto["n_matched"] == 3 and auto["jitter_added"]  # 3 < min_matches: jittered ground truth added
    assert len(auto["truth"]) == 3 + 3 * 2 and auto["jittered"].sum() == 6
    # the jittered boxes have no head: the head column carries the algorithm, flagged unavailable
    names = feature_names(CFG, head.config)
    x = auto["x"][auto["jittered"]]
    assert (x[:, names.index("head_available")] == 0).all()
    assert np.array_equal(x[:, names.index("head")], x[:, names.index("algorithm")])
    off = _samples(head, frames, jitter=False)
    assert len(off["truth"]) == 3 and not off["jitter_added"]
    j = jittered_frame(frames[1][2], np.random.default_rng(0), head.config)
    assert j["boxes"].shape == (1, 7) and not np.allclose(j["boxes"], frames[1][2]["boxes"])


def test_match_detections_greedy_by_score_and_ignore():
    gt = np.array([car(20.0), car(40.0)])
    dets = np.array([car(20.1), car(20.2), car(40.0)])
    m = match_detections(dets, [0.5, 0.9, 0.8], gt, [False, True], 0.5)
    assert m.tolist() == [-1, 0, -1]  # the higher score takes the car; the ignored one is never matched


def test_save_load_roundtrip(tmp_path):
    head = ResidualHead(CFG, ResidualConfig(azimuth_bins=5, hidden=(8,)), meta={"note": "x"})
    frames = _planted_set(4, 10)
    fit(head, _samples(head, frames), None, steps=20, batch_size=8)
    head.save(tmp_path / "r.pt")
    back = ResidualHead.load(tmp_path / "r.pt")
    assert back.config == head.config and back.meta == {"note": "x"}
    p, pred, _ = frames[0]
    assert np.array_equal(back.refine(p, pred), head.refine(p, pred))
    with pytest.raises(ValueError, match="no such file"):
        ResidualHead.load(tmp_path / "missing.pt")


@pytest.mark.parametrize("bad, msg", [({"azimuth_bins": 0}, "azimuth_bins"), ({"score_threshold": 1.0},
                                      "score_threshold"), ({"hidden": (0,)}, "hidden"), ({"match_iou": 0}, "match_iou")])
def test_config_rejects_bad_values(bad, msg):
    with pytest.raises(ValueError, match=msg):
        ResidualConfig(**bad)
    with pytest.raises(ValueError, match="unknown keys"):
        ResidualConfig.from_dict({"bins": 3})


def _tp(truth, head, alg, unl, scen):
    truth, head, alg = (np.asarray(v, float) for v in (truth, head, alg))
    return {"truth": truth, "head": head, "algorithm": alg, "fused": np.minimum(head, alg),
            "unlabeled": np.asarray(unl, float), "range": np.full(len(truth), 25.0),
            "scenario": np.asarray(scen, dtype=object)}


def test_compare_estimates_goal_logic():
    n = 40
    truth = np.r_[np.full(n, 0.5), np.full(n, 1.0)]  # levels 2 and 4
    head = np.r_[np.full(n, 0.6), np.full(n, 1.0)]
    alg = np.r_[np.full(n, 0.7), np.full(n, 1.0)]
    unl = np.r_[np.full(n, 0.3), np.zeros(n)]
    tp = _tp(truth, head, alg, unl, ["a"] * (2 * n))
    groups = np.arange(2 * n) % 10
    good = compare_estimates(tp, {**tp, "head": np.r_[np.full(n, 0.52), np.full(n, 1.0)]}, groups)
    assert good["goal"]["met"]
    r = good["subsets"]["levels 2-3"]
    assert r["residual"] == pytest.approx(0.02) and r["best"] == "head"
    # worse than the head on the visible objects, beyond the interval
    bad = compare_estimates(tp, {**tp, "head": np.r_[np.full(n, 0.52), np.full(n, 0.9)]}, groups)
    assert not bad["goal"]["no_subset_worse"] and "v4" in bad["goal"]["worse_subsets"]
    # levels 2-3 better than both but above 0.08: not met
    mid = compare_estimates(tp, {**tp, "head": np.r_[np.full(n, 0.59), np.full(n, 1.0)]}, groups)
    assert mid["goal"]["unlabelled"] and not mid["goal"]["levels_2_3"]
    with pytest.raises(ValueError, match="differ"):
        compare_estimates(tp, {**tp, "truth": truth[::-1]}, groups)


def _script():
    spec = importlib.util.spec_from_file_location("train_residual", ROOT / "scripts/train_residual.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_train_residual_refuses_non_empty_out(tmp_path):
    (tmp_path / "summary.md").write_text("x")
    with pytest.raises(SystemExit, match="is not empty.*--force"):
        _script().main(["--out", str(tmp_path), "--data", str(tmp_path / "none")])
    assert (tmp_path / "summary.md").read_text() == "x"
    with pytest.raises(SystemExit, match="no shards"):  # --force passes the check, then the missing data stops it
        _script().main(["--out", str(tmp_path), "--data", str(tmp_path / "none"), "--force",
                        "--model", str(ROOT / "simvis/data/detector.pt")])


@pytest.mark.slow
def test_train_residual_end_to_end_on_mixed_frames(tmp_path):
    """The script on a few frames of each split of data/mixed (the fast twin: the library tests above)."""
    if not (ROOT / "data/mixed/test").is_dir() or not (ROOT / "models/detector_mixed_3k_w0.pt").is_file():
        pytest.skip("needs data/mixed (results/detector/mixed/make_dataset.sh) and models/detector_mixed_3k_w0.pt")
    r = subprocess.run([sys.executable, str(ROOT / "scripts/train_residual.py"), "--max-frames", "8", "--steps",
                        "50", "--out", str(tmp_path / "out"), "--work", str(tmp_path / "work"), "--cache",
                        str(tmp_path / "cache")], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-2000:]
    assert (tmp_path / "out/residual.pt").is_file() and "Goal:" in (tmp_path / "out/summary.md").read_text()
