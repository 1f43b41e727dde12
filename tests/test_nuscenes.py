"""nuScenes from its JSON tables (simvis.datasets.nuscenes), on a tiny database the test writes.

The database is a complete nuScenes version folder (every table of the schema, so the devkit loads it too): one
scene of two samples, an ego pose turned and (in the second sample) tilted, the lidar mounted turned by -90 deg
as on nuScenes' car, a truck hiding a car, a bicycle aside, a camera key frame and a lidar sweep that are not the
LIDAR_TOP key frame. The boxes are planted in the LIDAR_TOP frame and taken to the global frame with scipy's
rotations (an independent path); the reader must bring them back.

The devkit cross-check runs where ``NUSCENES_DEVKIT_PYTHON`` names a Python with ``nuscenes-devkit`` installed,
in a venv of its own (docs/lidar.md): the devkit's ``get_sample_data`` boxes against the reader's, on the tiny
database and, with ``NUSCENES_ROOT``, on v1.0-mini.
"""

from __future__ import annotations

import json
import os
import struct
import subprocess
import zlib
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from simvis.datasets import nuscenes
from simvis.datasets.labeling import dataset_summary, label_dataset

VERSION = "v1.0-mini"
LIDAR_MOUNT = ([0.94, 0.0, 1.84], Rotation.from_euler("z", -90, degrees=True))
POSES = {  # sample -> ego pose (translation, rotation)
    "s1": ([600.0, 1650.0, 0.0], Rotation.from_euler("z", 30, degrees=True)),
    "s2": ([604.0, 1652.5, 0.0], Rotation.from_euler("ZYX", [34.0, 2.0, 1.0], degrees=True)),
}
#: (token, sample, category, visibility token, lidar-frame box [x, y, z, l, w, h, heading], lidar points)
OBJECTS = [
    ("a-truck", "s1", "vehicle.truck", "4", [10.0, 0.0, 0.0, 12.0, 2.5, 3.8, 0.0], 900),
    ("a-car", "s1", "vehicle.car", "1", [30.0, 0.0, -0.5, 4.6, 1.9, 1.6, 3.0], 0),
    ("a-bike", "s1", "vehicle.bicycle", "", [5.0, 8.0, -1.0, 1.8, 0.6, 1.4, -2.0], 40),
    ("a-car2", "s2", "vehicle.car", "3", [15.0, -3.0, -0.8, 4.5, 1.8, 1.5, 0.5], 120),
]
CATEGORIES = {"vehicle.truck": "c-truck", "vehicle.car": "c-car", "vehicle.bicycle": "c-bike"}


def quat(r: Rotation) -> list[float]:
    x, y, z, w = r.as_quat()  # scipy: scalar last; nuScenes: w, x, y, z
    return [float(w), float(x), float(y), float(z)]


def to_global(box, sample):
    """A lidar-frame simvis box as nuScenes' global translation, size (w, l, h) and rotation."""
    t_pose, r_pose = POSES[sample]
    t_cal, r_cal = LIDAR_MOUNT
    x, y, z, length, w, h, heading = box
    center = r_pose.apply(r_cal.apply([x, y, z]) + np.array(t_cal)) + np.array(t_pose)
    rot = r_pose * r_cal * Rotation.from_euler("z", heading)
    return [float(c) for c in center], [w, length, h], quat(rot)


def write_tiny_nuscenes(root: Path) -> Path:
    """The tiny database (module docstring) under ``root/v1.0-mini``; returns ``root``."""
    d = root / VERSION
    d.mkdir(parents=True)
    sensors = [{"token": "sen-lidar", "channel": "LIDAR_TOP", "modality": "lidar"},
               {"token": "sen-cam", "channel": "CAM_FRONT", "modality": "camera"}]
    calib = [{"token": "cs-lidar", "sensor_token": "sen-lidar", "translation": LIDAR_MOUNT[0],
              "rotation": quat(LIDAR_MOUNT[1]), "camera_intrinsic": []},
             {"token": "cs-cam", "sensor_token": "sen-cam", "translation": [1.7, 0.0, 1.5],
              "rotation": quat(Rotation.from_euler("ZYX", [-90, 0, -90], degrees=True)),
              "camera_intrinsic": [[1266.4, 0.0, 816.3], [0.0, 1266.4, 491.5], [0.0, 0.0, 1.0]]}]
    poses, sample_data, samples = [], [], []
    for k, (s, (t, r)) in enumerate(POSES.items()):
        stamp = 1_532_402_927_000_000 + 500_000 * k
        poses.append({"token": f"ep-{s}", "translation": t, "rotation": quat(r), "timestamp": stamp})
        samples.append({"token": s, "timestamp": stamp, "scene_token": "scene-1",
                        "prev": "" if k == 0 else "s1", "next": "s2" if k == 0 else ""})
        for channel, cs, key in (("LIDAR_TOP", "cs-lidar", True), ("CAM_FRONT", "cs-cam", True)):
            sample_data.append({"token": f"sd-{channel}-{s}", "sample_token": s, "ego_pose_token": f"ep-{s}",
                                "calibrated_sensor_token": cs, "timestamp": stamp, "fileformat": "pcd",
                                "is_key_frame": key, "height": 0, "width": 0,
                                "filename": f"samples/{channel}/{s}.bin", "prev": "", "next": ""})
    # a lidar sweep between the samples (not a key frame), at a pose far away: it must not be used
    poses.append({"token": "ep-sweep", "translation": [0.0, 0.0, 0.0], "rotation": [1.0, 0.0, 0.0, 0.0],
                  "timestamp": 1_532_402_927_250_000})
    sample_data.append({"token": "sd-sweep", "sample_token": "s2", "ego_pose_token": "ep-sweep",
                        "calibrated_sensor_token": "cs-lidar", "timestamp": 1_532_402_927_250_000,
                        "fileformat": "pcd", "is_key_frame": False, "height": 0, "width": 0,
                        "filename": "sweeps/LIDAR_TOP/x.bin", "prev": "", "next": ""})
    anns, instances = [], []
    for token, s, cat, vis, box, pts in OBJECTS:
        center, size, rot = to_global(box, s)
        anns.append({"token": token, "sample_token": s, "instance_token": f"i-{token}", "attribute_tokens": [],
                     "visibility_token": vis, "translation": center, "size": size, "rotation": rot,
                     "num_lidar_pts": pts, "num_radar_pts": 0, "prev": "", "next": ""})
        instances.append({"token": f"i-{token}", "category_token": CATEGORIES[cat], "nbr_annotations": 1,
                          "first_annotation_token": token, "last_annotation_token": token})
    tables = {
        "category": [{"token": t, "name": n, "description": n} for n, t in CATEGORIES.items()],
        "attribute": [{"token": "at-1", "name": "vehicle.moving", "description": ""}],
        "visibility": [{"token": str(k), "level": lvl, "description": lvl}
                       for k, lvl in enumerate(("v0-40", "v40-60", "v60-80", "v80-100"), start=1)],
        "instance": instances,
        "sensor": sensors,
        "calibrated_sensor": calib,
        "ego_pose": poses,
        "log": [{"token": "log-1", "logfile": "n015-tiny", "vehicle": "n015", "date_captured": "2018-07-24",
                 "location": "singapore-onenorth"}],
        "scene": [{"token": "scene-1", "name": "scene-0001", "description": "tiny", "log_token": "log-1",
                   "nbr_samples": 2, "first_sample_token": "s1", "last_sample_token": "s2"}],
        "sample": samples,
        "sample_data": sample_data,
        "sample_annotation": anns,
        "map": [{"token": "map-1", "log_tokens": ["log-1"], "category": "semantic_prior",
                 "filename": "maps/tiny.png"}],
    }
    for name, records in tables.items():
        (d / f"{name}.json").write_text(json.dumps(records, indent=1))
    (root / "maps").mkdir()
    (root / "maps" / "tiny.png").write_bytes(one_pixel_png())  # the devkit checks that the map mask exists
    return root


def one_pixel_png() -> bytes:
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    header = struct.pack(">IIBBBBB", 1, 1, 8, 0, 0, 0, 0)  # 1 x 1, 8-bit greyscale
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(b"\x00\x00")) + chunk(b"IEND", b"")


@pytest.fixture
def tiny(tmp_path):
    return write_tiny_nuscenes(tmp_path / "nuscenes")


def test_the_planted_lidar_frame_boxes_come_back(tiny):
    nusc = nuscenes.open_dataset(tiny, VERSION)
    assert [s["token"] for s in nusc.sample] == ["s1", "s2"]
    for sample in ("s1", "s2"):
        anns, boxes = nuscenes.lidar_boxes(nusc, sample)
        planted = [o for o in OBJECTS if o[1] == sample]
        assert [a["token"] for a in anns] == [o[0] for o in planted]
        np.testing.assert_allclose(boxes, [o[4] for o in planted], atol=1e-9)


def test_label_rows_of_a_sample(tiny):
    rows = nuscenes.label_sample(nuscenes.open_dataset(tiny, VERSION), "s1")
    assert [(r["object"], r["type"], r["simvis_class"]) for r in rows] == [
        ("a-truck", "vehicle.truck", "truck"), ("a-car", "vehicle.car", "car"), ("a-bike", "vehicle.bicycle",
                                                                                  "motorcycle")]
    vis = [r["visibility"] for r in rows]
    assert vis[0] == 1.0 and vis[1] == 0.0 and vis[2] == 1.0  # the car is wholly behind the truck
    assert [r["simvis_level"] for r in rows] == [4, 1, 4]
    assert [r["dataset_level"] for r in rows] == [4, 1, 0]  # '' (not annotated) is written 0
    assert [r["num_lidar_pts"] for r in rows] == [900, 0, 40]
    assert rows[0]["distance"] == pytest.approx(10.0) and rows[2]["heading"] == pytest.approx(-2.0)
    assert all(r["sensor"] == "LIDAR_TOP" and r["frame"] == "s1" and r["occluded"] == -1 for r in rows)


def test_the_labelling_path_runs_and_resumes_without_the_devkit(tiny, tmp_path):
    out = tmp_path / "nu.csv"
    run = label_dataset("nuscenes", tiny, out, version=VERSION)
    assert run.frames_labelled == 2 and len(run.rows) == 4
    again = label_dataset("nuscenes", tiny, out, version=VERSION)
    assert again.frames_labelled == 0 and again.frames_skipped == 2 and len(again.rows) == 4
    table = dataset_summary("nuscenes", run.rows)
    assert "| 1 v0-40 | 1 |" in table and "| other | 1 |" in table and "| all | 4 |" in table


def test_a_missing_version_folder_or_table_is_named(tiny):
    with pytest.raises(ValueError, match=r"no v1.0-trainval folder"):
        nuscenes.open_dataset(tiny, "v1.0-trainval")
    (tiny / VERSION / "ego_pose.json").unlink()
    with pytest.raises(ValueError, match=r"ego_pose.json: no such table"):
        nuscenes.open_dataset(tiny, VERSION)


def edit_table(root: Path, table: str, edit) -> Path:
    path = root / VERSION / f"{table}.json"
    records = json.loads(path.read_text())
    edit(records)
    path.write_text(json.dumps(records, indent=1))
    return path


def test_bad_tables_are_named_by_file_record_and_key(tiny):
    path = tiny / VERSION / "sample.json"
    path.write_text('[{"token": "s1",\n "timestamp": }]')
    with pytest.raises(ValueError, match=r"sample.json, line 2: not valid JSON"):
        nuscenes.open_dataset(tiny, VERSION)
    path.write_text(json.dumps([{"token": "s1"}, {"token": "s2"}]))
    edit_table(tiny, "sample_annotation", lambda rs: rs[1].pop("size"))
    with pytest.raises(ValueError, match=r"sample_annotation.json: sample_annotation record 'a-car' has no 'size'"):
        nuscenes.open_dataset(tiny, VERSION)
    edit_table(tiny, "sample_annotation", lambda rs: rs[1].update(size=[1.9, -4.6, 1.6]))
    with pytest.raises(ValueError, match=r"record 'a-car': size \[1.9, -4.6, 1.6\] must be positive"):
        nuscenes.label_sample(nuscenes.open_dataset(tiny, VERSION), "s1")
    edit_table(tiny, "sample_annotation", lambda rs: rs[1].update(size=[1.9, 4.6, 1.6], rotation=[0, 0, 0, 0]))
    with pytest.raises(ValueError, match=r"'a-car': 'rotation' must be 4 finite numbers \(a nonzero quaternion"):
        nuscenes.label_sample(nuscenes.open_dataset(tiny, VERSION), "s1")
    edit_table(tiny, "sample_annotation", lambda rs: rs[1].update(rotation=[1, 0, 0, 0], visibility_token="7"))
    with pytest.raises(ValueError, match=r"record 'a-car'.*visibility_token '7' is not one of '1'-'4'"):
        nuscenes.label_sample(nuscenes.open_dataset(tiny, VERSION), "s1")
    edit_table(tiny, "sample_annotation", lambda rs: rs[1].update(visibility_token="1", instance_token="i-gone"))
    with pytest.raises(ValueError, match=r"instance.json: no record with token 'i-gone'"):
        nuscenes.label_sample(nuscenes.open_dataset(tiny, VERSION), "s1")


def test_a_sample_without_a_lidar_key_frame_is_named(tiny):
    edit_table(tiny, "sample_data", lambda rs: rs.__setitem__(slice(None), [r for r in rs if r["sample_token"] != "s2"
                                                                             or "LIDAR" not in r["token"]]))
    nusc = nuscenes.open_dataset(tiny, VERSION)
    with pytest.raises(ValueError, match=r"sample_data.json: sample 's2' has no LIDAR_TOP key frame"):
        nuscenes.label_sample(nusc, "s2")


def test_quaternions_against_scipy():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(50, 4))
    ref = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()  # scipy normalises too
    np.testing.assert_allclose(nuscenes.quaternion_matrix(q), ref, atol=1e-12)


@pytest.mark.skipif(not os.environ.get("NUSCENES_ROOT"), reason="set NUSCENES_ROOT to a folder holding v1.0-mini")
def test_v1_0_mini_when_present():
    nusc = nuscenes.open_dataset(os.environ["NUSCENES_ROOT"], VERSION)
    token = nusc.sample[0]["token"]
    rows = nuscenes.label_sample(nusc, token)
    assert sorted(r["object"] for r in rows) == sorted(a["token"] for a in nusc.annotations(token))
    assert all(0.0 <= r["visibility"] <= 1.0 and r["dataset_level"] in (0, 1, 2, 3, 4) for r in rows)


# ------------------------------------------------------------------------------------- devkit cross-check

DEVKIT_BOXES = r"""
import json, sys
from nuscenes.nuscenes import NuScenes
from nuscenes.eval.common.utils import quaternion_yaw
nusc = NuScenes(version=sys.argv[2], dataroot=sys.argv[1], verbose=False)
out = {}
for s in nusc.sample[: int(sys.argv[3])]:
    _, boxes, _ = nusc.get_sample_data(s["data"]["LIDAR_TOP"])
    out[s["token"]] = [[b.token, *map(float, b.center), *map(float, b.wlh), float(quaternion_yaw(b.orientation)),
                        float(b.orientation.yaw_pitch_roll[0])] for b in boxes]
print(json.dumps(out))
"""

DEVKIT = os.environ.get("NUSCENES_DEVKIT_PYTHON")
ROOTS = ["tiny"] + (["mini"] if os.environ.get("NUSCENES_ROOT") else [])


@pytest.mark.skipif(not DEVKIT, reason="set NUSCENES_DEVKIT_PYTHON to a Python with nuscenes-devkit (docs/lidar.md)")
@pytest.mark.parametrize("which", ROOTS)
def test_the_reader_agrees_with_the_devkit(which, tmp_path):
    root = write_tiny_nuscenes(tmp_path / "nuscenes") if which == "tiny" else Path(os.environ["NUSCENES_ROOT"])
    n = 2 if which == "tiny" else 20
    proc = subprocess.run([DEVKIT, "-c", DEVKIT_BOXES, str(root), VERSION, str(n)], capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    devkit = json.loads(proc.stdout.strip().splitlines()[-1])
    nusc = nuscenes.open_dataset(root, VERSION)
    compared = 0
    for sample, theirs in devkit.items():
        anns, boxes = nuscenes.lidar_boxes(nusc, sample)
        assert [a["token"] for a in anns] == [b[0] for b in theirs]
        t = np.array([b[1:] for b in theirs], dtype=np.float64).reshape(-1, 8)
        np.testing.assert_allclose(boxes[:, :3], t[:, :3], atol=1e-6)  # centres, metres
        np.testing.assert_allclose(boxes[:, 3:6], t[:, [4, 3, 5]], atol=1e-9)  # (l, w, h) from wlh
        dyaw = np.angle(np.exp(1j * (boxes[:, 6] - t[:, 6])))  # the devkit's quaternion_yaw: the same projection
        np.testing.assert_allclose(dyaw, 0.0, atol=1e-9)
        dypr = np.angle(np.exp(1j * (boxes[:, 6] - t[:, 7])))  # pyquaternion's yaw_pitch_roll: close, not equal
        assert np.abs(dypr).max(initial=0.0) < 1e-3
        compared += len(anns)
    assert compared >= 4
