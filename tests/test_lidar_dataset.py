"""Tests of simvis.lidar_dataset (frames, shards, loader) and of scripts/make_lidar_dataset.py on real envs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import simvis
from simvis.lidar import VLP16, scan
from simvis.lidar_dataset import (
    CLASS_NAMES,
    POINT_SCALE,
    class_index,
    load_shard,
    load_shards,
    make_frame,
    write_shard,
)

ROOT = Path(__file__).resolve().parents[1]
SENSOR = (0.0, 0.0, 1.8)


def _scene(rng: np.random.Generator, n: int):
    from simvis.scenes import random_highway_scene

    boxes, classes = random_highway_scene(rng, n, extent=60.0, with_classes=True)
    return boxes, classes


def test_class_index():
    np.testing.assert_array_equal(class_index(["truck", "car", "motorcycle"]), [1, 0, 2])
    with pytest.raises(ValueError, match=r"classes\[1\] = 'bus'"):
        class_index(["car", "bus"])


def test_make_frame_labels_are_exact_visibility_and_point_counts():
    rng = np.random.default_rng(0)
    boxes, labels = _scene(rng, 15)
    occ = np.array([[8.0, 9.0, 2.0, 10.0, 1.0, 4.0, 0.0]])
    fr = make_frame(boxes, labels, occluders=occ, ids=np.arange(15) + 100, pattern=VLP16, rng=3)
    np.testing.assert_allclose(
        fr["visibility"], simvis.visibility(boxes, SENSOR, ordering="depth", occluders=occ), atol=1e-6
    )
    s = scan(boxes, SENSOR, occluders=occ, pattern=VLP16, rng=3)
    np.testing.assert_array_equal(fr["points"], s.points)
    np.testing.assert_array_equal(fr["point_box"], s.box_index)
    for i in range(15):
        assert fr["num_points"][i] == (s.box_index == i).sum()
    np.testing.assert_array_equal(fr["ids"], np.arange(15) + 100)
    assert fr["boxes"].dtype == np.float32 and fr["points"].dtype == np.float32
    # a fully hidden box has no points; visible ones near the sensor do
    assert (fr["num_points"][fr["visibility"] == 0] == 0).all()


def test_make_frame_bad_input():
    boxes = np.array([[10.0, 0.0, 0.8, 4.5, 2.0, 1.6, 0.0]])
    with pytest.raises(ValueError, match=r"labels\[0\] = 3"):
        make_frame(boxes, [3], visibility=[1.0])
    with pytest.raises(ValueError, match="labels: expected shape"):
        make_frame(boxes, [0, 1], visibility=[1.0])
    with pytest.raises(ValueError, match=r"visibility\[0\] = 1.5"):
        make_frame(boxes, [0], visibility=[1.5])
    with pytest.raises(ValueError, match="boxes row 0"):
        make_frame([[10.0, 0.0, 0.8, -4.5, 2.0, 1.6, 0.0]], [0], visibility=[1.0])


def _frames(n_frames: int = 3):
    rng = np.random.default_rng(1)
    frames = []
    for f in range(n_frames):
        n = [0, 7, 12][f % 3]
        boxes, labels = _scene(rng, n) if n else (np.zeros((0, 7)), np.zeros(0, dtype=np.int64))
        occ = np.zeros((0, 7)) if f != 1 else np.array([[-20.0, 10.0, 2.0, 5.0, 1.0, 4.0, 0.3]])
        frames.append(make_frame(boxes, labels, occluders=occ, pattern=VLP16, rng=f))
    return frames


def test_shard_round_trip(tmp_path):
    frames = _frames(3)
    path = write_shard(tmp_path / "train" / "a.npz", frames, {"env": "test-env", "seed": 5}, steps=[0, 3, 6])
    assert [p.name for p in path.parent.iterdir()] == ["a.npz"]  # no temporary file left behind
    back = load_shard(path)
    assert len(back) == 3
    for f, (a, b) in enumerate(zip(frames, back)):
        assert b["points"].dtype == np.float32 and b["points"].shape == a["points"].shape
        np.testing.assert_allclose(b["points"], a["points"], atol=POINT_SCALE / 2 + 1e-6)
        np.testing.assert_allclose(b["intensity"], a["intensity"], atol=0.5 / 255 + 1e-6)
        for key in ("point_box", "boxes", "labels", "visibility", "ids", "num_points", "occluders"):
            np.testing.assert_array_equal(b[key], a[key], err_msg=key)
        assert b["env"] == "test-env" and b["seed"] == 5 and b["step"] == 3 * f and b["shard"] == "a.npz"
        assert b["sensor_height"] == pytest.approx(1.8)
    assert back[0]["boxes"].shape == (0, 7) and back[1]["occluders"].shape == (1, 7)
    # a standard npz: numpy reads it, with the metadata as JSON
    with np.load(path) as z:
        assert json.loads(str(z["meta"]))["format_version"] == 1


def test_load_shards_iterates_all_frames_and_shuffles_reproducibly(tmp_path):
    frames = _frames(3)
    for name in ("b.npz", "a.npz", "c.npz"):
        write_shard(tmp_path / name, frames, {"env": name})
    seq = list(load_shards(tmp_path))
    assert [(f["shard"], f["step"]) for f in seq] == [
        (s, i) for s in ("a.npz", "b.npz", "c.npz") for i in range(3)
    ]
    sh1 = [(f["shard"], f["step"]) for f in load_shards(tmp_path, shuffle=True, rng=4)]
    sh2 = [(f["shard"], f["step"]) for f in load_shards(tmp_path, shuffle=True, rng=4)]
    assert (
        sh1 == sh2
        and sorted(sh1) == sorted((f["shard"], f["step"]) for f in seq)
        and sh1 != [(f["shard"], f["step"]) for f in seq]
    )
    assert len(list(load_shards([tmp_path / "a.npz"]))) == 3


def test_shard_errors(tmp_path):
    frames = _frames(2)
    with pytest.raises(ValueError, match="at least one frame"):
        write_shard(tmp_path / "x.npz", [])
    bad = dict(frames[1])
    del bad["visibility"]
    with pytest.raises(ValueError, match=r"frames\[0\]: missing key"):
        write_shard(tmp_path / "x.npz", [bad])
    far = dict(frames[0])
    far["points"] = np.array([[200.0, 0.0, 0.0]], dtype=np.float32)
    far["intensity"], far["point_box"] = np.zeros(1), np.full(1, -1)
    with pytest.raises(ValueError, match="within"):
        write_shard(tmp_path / "x.npz", [far])
    short = dict(frames[1])
    short["labels"] = short["labels"][:-1]
    with pytest.raises(ValueError, match=r"frames\[0\]\['labels'\]"):
        write_shard(tmp_path / "x.npz", [short])
    assert not list(tmp_path.iterdir())  # nothing written by the failures
    with pytest.raises(ValueError, match="no such shard"):
        list(load_shards(tmp_path / "missing"))
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a readable lidar shard"):
        load_shard(tmp_path / "junk.npz")
    np.savez(tmp_path / "v2.npz", meta=np.array(json.dumps({"format_version": 2})))
    with pytest.raises(ValueError, match="format version 2"):
        load_shard(tmp_path / "v2.npz")


def _run_script(argv: list[str], out: Path) -> dict:
    """Run scripts/make_lidar_dataset.py in a fresh process; its summary is ``<out>/info.json``."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    res = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "make_lidar_dataset.py"), *argv],
        capture_output=True, text=True, env=env, timeout=600,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads((out / "info.json").read_text())


def test_make_lidar_dataset_script_small_run_and_resume(tmp_path):
    argv = [
        "--out",
        str(tmp_path),
        "--train-seeds",
        "2",
        "--val-seeds",
        "1",
        "--densities",
        "1.5",
        "--frames",
        "2",
        "--workers",
        "2",
        "--pattern",
        "vlp16",
    ]
    info = _run_script(argv, tmp_path)
    train = sorted((tmp_path / "train").glob("*.npz"))
    val = sorted((tmp_path / "val").glob("*.npz"))
    assert [p.name for p in train] == ["highway-fast-v0_d1.5_s0.npz", "highway-fast-v0_d1.5_s1.npz"]
    assert [p.name for p in val] == ["highway-fast-v0_d1.5_s100000.npz"]
    assert info["totals"]["train"]["shards"] == 2 and info["totals"]["val"]["shards"] == 1
    frames = list(load_shards(tmp_path / "train"))
    assert 2 <= len(frames) <= 4 and {f["seed"] for f in frames} == {0, 1}
    assert all(f["env"] == "simvis/highway-fast-v0" for f in frames)
    assert sum(len(f["labels"]) for f in frames) > 5
    for f in frames:
        assert set(np.unique(f["labels"])).issubset(range(len(CLASS_NAMES)))
        assert len(f["points"]) > 1000
        # the labels are the exact visibility of the stored scene (float32 storage of the boxes aside)
        vis = simvis.visibility(
            f["boxes"].astype(np.float64),
            (0, 0, f["sensor_height"]),
            ordering="depth",
            occluders=f["occluders"].astype(np.float64),
        )
        # stored boxes are those within 120 m, the visibility was computed with all of them: nearer ones match
        near = np.hypot(f["boxes"][:, 0], f["boxes"][:, 1]) < 100
        np.testing.assert_allclose(f["visibility"][near], vis[near], atol=2e-3)
        hit = f["num_points"] > 0
        assert (f["visibility"][hit] > 0).all()
    # resumable: a second run makes nothing and leaves the shards untouched
    mtimes = [p.stat().st_mtime_ns for p in train + val]
    info2 = _run_script(argv, tmp_path)
    assert info2["made_now"]["shards"] == 0
    assert [p.stat().st_mtime_ns for p in train + val] == mtimes
    # reproducible: the same episode made again is identical
    again = tmp_path / "again"
    _run_script(
        [
            "--out",
            str(again),
            "--train-seeds",
            "1",
            "--val-seeds",
            "0",
            "--densities",
            "1.5",
            "--frames",
            "2",
            "--workers",
            "1",
            "--pattern",
            "vlp16",
        ],
        again,
    )
    a, b = load_shard(train[0]), load_shard(again / "train" / train[0].name)
    assert len(a) == len(b)
    for fa, fb in zip(a, b):
        np.testing.assert_array_equal(fa["points"], fb["points"])
        np.testing.assert_array_equal(fa["boxes"], fb["boxes"])


def test_load_with_point_range_crops_points_only(tmp_path):
    frames = _frames(2)
    path = write_shard(tmp_path / "a.npz", frames)
    full = load_shard(path)
    crop = (-10.0, -5.0, -1.0, 30.0, 5.0, 3.0)
    cut = load_shard(path, point_range=crop)
    for a, b in zip(full, cut):
        inside = ((a["points"] >= np.float32(crop[:3])) & (a["points"] < np.float32(crop[3:]))).all(1)
        assert 0 < inside.sum() < len(a["points"])
        np.testing.assert_array_equal(b["points"], a["points"][inside])
        np.testing.assert_array_equal(b["point_box"], a["point_box"][inside])
        np.testing.assert_array_equal(b["intensity"], a["intensity"][inside])
        np.testing.assert_array_equal(b["num_points"], a["num_points"])  # counts the whole scan
        np.testing.assert_array_equal(b["boxes"], a["boxes"])
    assert len(list(load_shards(tmp_path, point_range=crop))) == 2
    with pytest.raises(ValueError, match="point_range"):
        load_shard(path, point_range=(0, 0, 0, -1, 1, 1))
    with pytest.raises(ValueError, match="point_range"):
        list(load_shards(tmp_path, point_range=(0, 1)))
