"""simvis.datasets.kitti_calibration, kitti_labels and kitti_visibility against hand-checked conversions, KITTI's
own corner construction and OpenPCDet's rule."""

from __future__ import annotations

import numpy as np
import pytest

import simvis
from simvis.boxes import box_corners
from simvis.datasets.kitti_calibration import (
    KittiCalib,
    camera_to_velodyne,
    read_calib,
    velodyne_to_camera,
    write_calib,
)
from simvis.datasets.kitti_labels import difficulty, read_labels, write_labels
from simvis.datasets.kitti_visibility import label_frame

# a camera 0.27 m ahead of and 0.08 m above the velodyne, axes exactly the velodyne's (permuted)
ALIGNED = KittiCalib.axis_aligned(translation=(0.0, -0.08, -0.27))


def _rot(axis: int, a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    i, j = [k for k in range(3) if k != axis]
    m = np.eye(3)
    m[i, i], m[i, j], m[j, i], m[j, j] = c, -s, s, c
    return m


def _tilted_calib() -> KittiCalib:
    """A calibration with KITTI's structure and tilts of its order (~0.5 deg), exactly orthonormal."""
    base = ALIGNED.Tr_velo_to_cam[:, :3]
    tr = np.zeros((3, 4))
    tr[:, :3] = _rot(0, 0.004) @ _rot(1, -0.008) @ _rot(2, 0.006) @ base
    tr[:, 3] = (-0.0246, -0.0613, -0.3321)
    r0 = _rot(0, 0.0041) @ _rot(1, -0.0085) @ _rot(2, 0.0101)
    p2 = np.array([[707.05, 0.0, 604.08, 45.76], [0.0, 707.05, 180.51, -0.35], [0.0, 0.0, 1.0, 0.005]])
    return KittiCalib(R0_rect=r0, Tr_velo_to_cam=tr, P2=p2, P0=p2 * [1, 1, 1, 0], Tr_imu_to_velo=np.eye(3, 4))


def _kitti_devkit_corners(dims, loc, ry) -> np.ndarray:
    """KITTI devkit's compute_box_3d (camera frame): l along x, height up from the bottom (-y), w along z."""
    h, w, length = dims
    x = np.array([1, 1, -1, -1, 1, 1, -1, -1]) * length / 2
    y = np.array([0, 0, 0, 0, -1, -1, -1, -1]) * h
    z = np.array([1, -1, -1, 1, 1, -1, -1, 1]) * w / 2
    rot = np.array([[np.cos(ry), 0, np.sin(ry)], [0, 1, 0], [-np.sin(ry), 0, np.cos(ry)]])
    return (rot @ np.stack([x, y, z])).T + loc


def _same_corners(a, b, atol):
    """The two sets of 8 corners match one to one within ``atol`` (whatever their order)."""
    d = np.linalg.norm(a[:, None] - b[None], axis=-1)
    nearest = d.argmin(1)
    assert sorted(nearest.tolist()) == list(range(8)), "not a one-to-one match"
    assert d[np.arange(8), nearest].max() <= atol, d[np.arange(8), nearest].max()


# ---------------------------------------------------------------------------------------------- conversion


def test_velodyne_corners_by_hand():
    """Worked by hand: camera (x right, y down, z forward) = velodyne (-y, -z, x) + (0, -0.08, -0.27)."""
    dims = [[1.5, 1.6, 4.0], [1.5, 1.6, 4.0]]
    loc = [[1.0, 1.65, 20.0], [-3.0, 1.65, 10.0]]
    boxes = camera_to_velodyne(dims, loc, [0.0, np.pi / 2], ALIGNED)
    # car 1: bottom centre at velodyne (20.27, -1.0, -1.73); length (4 m) along camera x = velodyne -y
    np.testing.assert_allclose(boxes[0], [20.27, -1.0, -0.98, 4.0, 1.6, 1.5, -np.pi / 2], atol=1e-12)
    expect = np.array([[x, y, z] for x in (19.47, 21.07) for y in (-3.0, 1.0) for z in (-1.73, -0.23)])
    _same_corners(box_corners(boxes[:1])[0], expect, 1e-12)
    # car 2: ry = pi/2 puts the length along camera -z = velodyne -x: heading pi
    expect = np.array([[x, y, z] for x in (8.27, 12.27) for y in (2.2, 3.8) for z in (-1.73, -0.23)])
    _same_corners(box_corners(boxes[1:])[0], expect, 1e-12)
    assert abs(abs(boxes[1, 6]) - np.pi) < 1e-12


def test_corners_match_kittis_own_construction():
    """Any rotation: the devkit's camera-frame corners, mapped to the velodyne, are the simvis box's corners."""
    rng = np.random.default_rng(4)
    for _ in range(20):
        dims = rng.uniform([1.0, 0.5, 0.5], [4.0, 3.0, 12.0])
        loc = rng.uniform([-20, 0.5, 2], [20, 2.5, 60])
        ry = rng.uniform(-np.pi, np.pi)
        box = camera_to_velodyne([dims], [loc], [ry], ALIGNED)
        _same_corners(box_corners(box)[0], ALIGNED.rect_to_velo(_kitti_devkit_corners(dims, loc, ry)), 1e-9)


def test_tilted_calibration_agrees_with_openpcdets_rule():
    """OpenPCDet's boxes3d_kitti_camera_to_lidar (rect_to_lidar of the bottom centre, z += h / 2,
    heading = -(ry + pi / 2)) assumes untilted axes; with KITTI-sized tilts its centre is off by exactly
    h / 2 x |camera up - velodyne up| (about 1 cm per metre of height) and its heading by < 0.02 rad, and the
    exact box's centre is the centre of KITTI's mapped corners."""
    calib = _tilted_calib()
    rng = np.random.default_rng(5)
    n = 50
    dims = rng.uniform([1.0, 0.5, 0.5], [4.0, 3.0, 12.0], (n, 3))
    loc = rng.uniform([-20, 0.5, 2], [20, 2.5, 60], (n, 3))
    ry = rng.uniform(-np.pi, np.pi, n)
    boxes = camera_to_velodyne(dims, loc, ry, calib)
    m = np.linalg.inv(calib.velo_to_rect_matrix)
    bottom = loc @ m[:3, :3].T + m[:3, 3]
    openpcdet_centre = bottom + np.c_[np.zeros(n), np.zeros(n), dims[:, 0] / 2]
    # the two raise the bottom centre by h / 2 along different "up" axes: the camera's -y, the velodyne's z
    camera_up = m[:3, :3] @ [0.0, -1.0, 0.0]
    gap = np.linalg.norm(camera_up - [0.0, 0.0, 1.0])
    assert 0.005 < gap < 0.03  # tilted by about a degree, as KITTI's
    np.testing.assert_allclose(np.linalg.norm(boxes[:, :3] - openpcdet_centre, axis=1), dims[:, 0] / 2 * gap, rtol=1e-9)
    d_heading = (boxes[:, 6] + ry + np.pi / 2 + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(d_heading).max() < 0.02
    np.testing.assert_allclose(boxes[:, 3:6], dims[:, [2, 1, 0]])
    for i in range(n):
        corners = calib.rect_to_velo(_kitti_devkit_corners(dims[i], loc[i], ry[i]))
        np.testing.assert_allclose(corners.mean(0), boxes[i, :3], atol=1e-9)
        _same_corners(box_corners(boxes[i : i + 1])[0], corners, 0.15)  # a 12 m box tilted ~0.5 deg


def test_round_trip_in_memory_and_through_files(tmp_path):
    rng = np.random.default_rng(6)
    n = 30
    boxes = np.column_stack(
        [rng.uniform(2, 60, n), rng.uniform(-20, 20, n), rng.uniform(-1.5, -0.5, n),
         rng.uniform(0.5, 12, (n, 1)), rng.uniform(0.5, 3, (n, 1)), rng.uniform(1, 4, (n, 1)),
         rng.uniform(-np.pi, np.pi, n)]
    )
    # exact for an axis-aligned calibration
    back = camera_to_velodyne(*velodyne_to_camera(boxes, ALIGNED), ALIGNED)
    np.testing.assert_allclose(back, boxes, atol=1e-9)
    # second order in the tilt for a tilted one
    calib = _tilted_calib()
    back = camera_to_velodyne(*velodyne_to_camera(boxes, calib), calib)
    np.testing.assert_allclose(back[:, :6], boxes[:, :6], atol=1e-9)
    assert np.abs((back[:, 6] - boxes[:, 6] + np.pi) % (2 * np.pi) - np.pi).max() < 2e-4
    # through KITTI's text files (labels printed to 6 decimals)
    dims, loc, ry = velodyne_to_camera(boxes, calib)
    write_labels(tmp_path / "000001.txt", ["Car"] * n, dims, loc, ry)
    write_calib(tmp_path / "calib.txt", calib)
    calib2 = read_calib(tmp_path / "calib.txt")
    for key in ("R0_rect", "Tr_velo_to_cam", "P2", "P0", "Tr_imu_to_velo"):
        np.testing.assert_allclose(getattr(calib2, key), getattr(calib, key), atol=1e-12)
    lab = read_labels(tmp_path / "000001.txt")
    assert lab.type == ("Car",) * n and lab.line.tolist() == list(range(1, n + 1))
    back = camera_to_velodyne(lab.dims, lab.location, lab.rotation_y, calib2)
    np.testing.assert_allclose(back[:, :6], boxes[:, :6], atol=2e-6)


# ---------------------------------------------------------------------------------------------- labelling


def _frame(tmp_path, objects, calib=ALIGNED, name="000000"):
    """Write one frame from (type, h, w, l, x, y, z, ry, occluded) tuples; return its label and calib paths."""
    types = [o[0] for o in objects]
    arr = np.array([o[1:8] for o in objects], dtype=np.float64).reshape(-1, 7)
    occ = [o[8] for o in objects]
    (tmp_path / "label_2").mkdir(exist_ok=True)
    (tmp_path / "calib").mkdir(exist_ok=True)
    label = write_labels(tmp_path / "label_2" / f"{name}.txt", types, arr[:, :3], arr[:, 3:6], arr[:, 6], occluded=occ)
    return label, write_calib(tmp_path / "calib" / f"{name}.txt", calib)


def test_a_box_hidden_behind_another(tmp_path):
    """A truck 4-16 m ahead (in the velodyne frame) hides a car 28-32 m ahead on the same line entirely: its
    silhouette (half-width 0.8 / 28 rad, top -0.23 / 28 rad, bottom -1.73 / 28 rad) lies inside the truck's
    (half-width 1.25 / 16, top above the horizon, bottom -1.73 / 16)."""
    # velodyne bottom centres (10, 0, -1.73) and (30, 0, -1.73) -> camera (0, 1.73 - 0.08, x - 0.27)
    label, calib = _frame(
        tmp_path,
        [("Truck", 3.8, 2.5, 12.0, 0.0, 1.65, 9.73, -np.pi / 2, 0), ("Car", 1.5, 1.6, 4.0, 0.0, 1.65, 29.73, -np.pi / 2, 2)],
    )
    rows = label_frame(label, calib)
    assert [r["type"] for r in rows] == ["Truck", "Car"]
    np.testing.assert_allclose([rows[0]["x"], rows[0]["y"], rows[0]["z"]], [10.0, 0.0, 0.17], atol=1e-9)
    assert abs(np.sin(rows[1]["heading"])) < 1e-6  # along the road (ry printed to 6 decimals)
    assert rows[0]["visibility"] == 1.0 and rows[1]["visibility"] == 0.0
    assert rows[1]["occluded"] == rows[1]["dataset_level"] == 2 and rows[1]["simvis_level"] == 1
    assert rows[0]["simvis_class"] == "truck" and rows[1]["simvis_class"] == "car"
    # moved 12 m to the side, out of the truck's silhouette (azimuth 0.34 > 0.30 rad), it is seen whole
    label, calib = _frame(
        tmp_path,
        [("Truck", 3.8, 2.5, 12.0, 0.0, 1.65, 9.73, -np.pi / 2, 0), ("Car", 1.5, 1.6, 4.0, -12.0, 1.65, 29.73, -np.pi / 2, 0)],
    )
    assert [r["visibility"] for r in label_frame(label, calib)] == [1.0, 1.0]


def test_dontcare_is_ignored_and_misc_scored_and_occluding(tmp_path):
    objects = [
        ("Misc", 3.8, 2.5, 12.0, 0.0, 1.65, 9.73, -np.pi / 2, 0),  # a trailer in front
        ("Car", 1.5, 1.6, 4.0, 0.0, 1.65, 29.73, -np.pi / 2, 2),
        ("Pedestrian", 1.8, 0.6, 0.8, -6.0, 1.65, 15.0, 0.0, 0),
    ]
    label, calib = _frame(tmp_path, objects)
    with open(label, "a") as f:  # KITTI's DontCare lines: no 3D box
        f.write("DontCare -1 -1 -10 503.89 169.71 590.61 190.13 -1 -1 -1 -1000 -1000 -1000 -10\n")
    rows = label_frame(label, calib)
    assert [r["type"] for r in rows] == ["Misc", "Car", "Pedestrian"]
    assert [r["object"] for r in rows] == ["1", "2", "3"]
    assert rows[0]["simvis_class"] == "" and rows[1]["visibility"] == 0.0
    # the same frame without the Misc box: the car is visible, the DontCare line still hides nothing
    label, calib = _frame(tmp_path, objects[1:])
    with open(label, "a") as f:
        f.write("DontCare -1 -1 -10 503.89 169.71 590.61 190.13 -1 -1 -1 -1000 -1000 -1000 -10\n")
    rows = label_frame(label, calib)
    assert [r["type"] for r in rows] == ["Car", "Pedestrian"] and rows[0]["visibility"] == 1.0


def test_visibility_is_simvis_visibility_of_the_converted_frame(tmp_path):
    rng = np.random.default_rng(8)
    objs = [("Car", 1.5, 1.7, 4.3, rng.uniform(-12, 12), 1.65, rng.uniform(5, 50), rng.uniform(-3, 3), 0) for _ in range(12)]
    label, calib = _frame(tmp_path, objs, calib=_tilted_calib())
    rows = label_frame(label, calib)
    lab = read_labels(label)
    boxes = camera_to_velodyne(lab.dims, lab.location, lab.rotation_y, read_calib(calib))
    np.testing.assert_array_equal([r["visibility"] for r in rows], simvis.visibility(boxes, (0, 0, 0), contains_sensor="zero"))
    assert {r["difficulty"] for r in rows} == {"easy"}


def test_difficulty_follows_kittis_limits():
    bbox = [[0, 0, 10, 40], [0, 0, 10, 39.9], [0, 0, 10, 25], [0, 0, 10, 100], [0, 0, 10, 100], [0, 0, 10, 100]]
    occ = [0, 0, 1, 2, 3, 0]
    trunc = [0.15, 0.0, 0.3, 0.5, 0.0, 0.51]
    assert difficulty(bbox, occ, trunc) == ["easy", "moderate", "moderate", "hard", "none", "none"]


# ---------------------------------------------------------------------------------------------- bad files


def _good_calib_text() -> str:
    return "".join(
        f"{k}: " + " ".join(f"{v:.6e}" for v in m.ravel()) + "\n"
        for k, m in [
            ("P0", np.hstack([np.eye(3), np.zeros((3, 1))])), ("P1", np.hstack([np.eye(3), np.zeros((3, 1))])),
            ("P2", np.hstack([np.eye(3), np.zeros((3, 1))])), ("P3", np.hstack([np.eye(3), np.zeros((3, 1))])),
            ("R0_rect", np.eye(3)), ("Tr_velo_to_cam", ALIGNED.Tr_velo_to_cam), ("Tr_imu_to_velo", np.eye(3, 4)),
        ]
    )


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda t: t.replace("R0_rect: 1.000000e+00", "R0_rect: 2.000000e+00"), r"line 5: R0_rect is not a rotation"),
        (lambda t: t.replace("Tr_velo_to_cam: 0.000000e+00 -1.000000e+00", "Tr_velo_to_cam: 0.000000e+00 1.000000e+00"),
         r"line 6: Tr_velo_to_cam is not a rotation"),  # a reflection (det -1)
        (lambda t: t.replace("Tr_velo_to_cam: 0.000000e+00 ", "Tr_velo_to_cam: "), r"line 6: Tr_velo_to_cam has 11 numbers"),
        (lambda t: "\n".join(s for s in t.splitlines() if not s.startswith("Tr_velo")), r"no Tr_velo_to_cam line"),
        (lambda t: t.replace("P2: 1.000000e+00", "P2: abc"), r"line 3: P2: 'abc' is not a number"),
        (lambda t: t.replace("P2: 1.000000e+00", "P2: nan"), r"line 3: P2: 'nan' is not finite"),
        (lambda t: t.replace("P3: 1.000000e+00", "P3: -1.000000e+00"), r"line 4: P3 is not a rectified camera"),
        (lambda t: t + "R0_rect: 1 0 0 0 1 0 0 0 1\n", r"line 8: R0_rect given twice \(first on line 5\)"),
        (lambda t: t + "garbage line\n", r"line 8: expected 'KEY: numbers'"),
    ],
)
def test_wrong_calibration_is_refused(tmp_path, edit, match):
    good = tmp_path / "good.txt"
    good.write_text(_good_calib_text())
    read_calib(good)
    bad = tmp_path / "bad.txt"
    bad.write_text(edit(_good_calib_text()))
    with pytest.raises(ValueError, match=rf"bad.txt(, )?.*{match}"):
        read_calib(bad)


GOOD_LINE = "Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59"


@pytest.mark.parametrize(
    ("line", "match"),
    [
        ("Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70", "line 2: 14 fields"),
        ("Bus" + GOOD_LINE[3:], "line 2: unknown type 'Bus'"),
        (GOOD_LINE.replace("46.70", "4x.70"), "line 2: '4x.70' is not a number"),
        (GOOD_LINE.replace("Car 0.00 0", "Car 0.00 5"), "line 2: occluded = 5"),
        (GOOD_LINE.replace("Car 0.00", "Car 1.50"), r"line 2: truncated = 1.50"),
        (GOOD_LINE.replace("1.65 1.67 3.64", "1.65 -1 3.64"), "line 2: dimensions"),
        (GOOD_LINE.replace("46.70", "inf"), "line 2: a field is not finite"),
        (GOOD_LINE + " 0.93", "line 2: some lines have a score"),
    ],
)
def test_bad_label_file_names_file_and_line(tmp_path, line, match):
    p = tmp_path / "000007.txt"
    p.write_text(GOOD_LINE + "\n" + line + "\n")
    with pytest.raises(ValueError, match=rf"000007.txt, {match}"):
        read_labels(p)


def test_missing_files_are_named(tmp_path):
    with pytest.raises(ValueError, match="nothere.txt: cannot read the labels"):
        read_labels(tmp_path / "nothere.txt")
    with pytest.raises(ValueError, match="nothere.txt: cannot read the calibration"):
        read_calib(tmp_path / "nothere.txt")


def test_box_containing_the_sensor_gets_the_policy(tmp_path):
    label, calib = _frame(tmp_path, [("Car", 1.5, 1.6, 4.0, 0.0, 1.0, 0.0, 0.0, 0)])  # around the velodyne
    assert label_frame(label, calib)[0]["visibility"] == 0.0
    assert label_frame(label, calib, contains_sensor="one")[0]["visibility"] == 1.0
    with pytest.raises(ValueError, match="000000.txt"):
        label_frame(label, calib, contains_sensor="raise")


def test_visibility_from_the_camera(tmp_path):
    """sensor='camera' sees from P2's optical centre. With a (synthetic) camera 2 m left of the velodyne, a sliver
    of the car behind the truck shows past the truck's left edge (azimuth -0.0432 vs -0.0476 rad)."""
    p2 = np.hstack([np.eye(3), [[2.0], [0.0], [0.0]]])  # K = I, t = (2, 0, 0): centre at rect (-2, 0, 0)
    calib = KittiCalib(R0_rect=ALIGNED.R0_rect, Tr_velo_to_cam=ALIGNED.Tr_velo_to_cam, P2=p2)
    np.testing.assert_allclose(calib.camera_centre(2), [0.27, 2.0, -0.08], atol=1e-12)  # by hand
    label, calib_path = _frame(
        tmp_path,
        [("Truck", 3.8, 2.5, 12.0, 0.0, 1.65, 9.73, -np.pi / 2, 0), ("Car", 1.5, 1.6, 4.0, 0.0, 1.65, 29.73, -np.pi / 2, 2)],
        calib=calib,
    )
    velo = label_frame(label, calib_path)
    cam = label_frame(label, calib_path, sensor="camera")
    assert velo[1]["visibility"] == 0.0 and 0.0 < cam[1]["visibility"] < 0.2
    assert [r["sensor"] for r in cam] == ["camera", "camera"] and cam[1]["x"] == velo[1]["x"]
    lab = read_labels(label)
    boxes = camera_to_velodyne(lab.dims, lab.location, lab.rotation_y, read_calib(calib_path))
    assert [r["visibility"] for r in cam] == simvis.visibility(boxes, [0.27, 2.0, -0.08]).tolist()
    with pytest.raises(ValueError, match="sensor = 'radar'"):
        label_frame(label, calib_path, sensor="radar")
    with pytest.raises(ValueError, match="no P1"):
        KittiCalib(R0_rect=np.eye(3), Tr_velo_to_cam=ALIGNED.Tr_velo_to_cam).camera_centre(1)


def test_detection_results_with_scores_are_read(tmp_path):
    p = tmp_path / "000008.txt"
    p.write_text(GOOD_LINE + " 0.93\n" + GOOD_LINE + " 0.5\n")
    lab = read_labels(p)
    np.testing.assert_array_equal(lab.score, [0.93, 0.5])
    np.testing.assert_array_equal(lab.dims[0], [1.65, 1.67, 3.64])
    assert np.isnan(read_labels(_write(tmp_path / "000009.txt", GOOD_LINE + "\n")).score).all()
    assert len(read_labels(_write(tmp_path / "000010.txt", "\n"))) == 0


def _write(path, text):
    path.write_text(text)
    return path
