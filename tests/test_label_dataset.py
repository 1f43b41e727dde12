"""Labelling a whole dataset: rows, resume, atomic files, errors, the command line, nuScenes when installed."""

from __future__ import annotations

import csv
import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from simvis.datasets.kitti_calibration import KittiCalib, write_calib
from simvis.datasets.kitti_labels import write_labels
from simvis.datasets.labeling import dataset_summary, label_dataset
from simvis.datasets.table import COLUMNS, read_rows, summary_table, write_rows

ROOT = Path(__file__).resolve().parents[1]
CALIB = KittiCalib.axis_aligned(translation=(0.0, -0.08, -0.27))
DONTCARE = "DontCare -1 -1 -10 503.89 169.71 590.61 190.13 -1 -1 -1 -1000 -1000 -1000 -10\n"


def make_kitti_tree(root: Path) -> Path:
    """Four frames in KITTI's layout (training/label_2, training/calib): a car hidden behind a truck, a car beside
    it in the open, a Misc trailer hiding a van with a pedestrian aside, a frame with DontCare only."""
    split = root / "training"
    (split / "label_2").mkdir(parents=True)
    (split / "calib").mkdir(parents=True)
    frames = {
        "000000": [("Truck", 3.8, 2.5, 12.0, 0.0, 1.65, 9.73, -np.pi / 2, 0),
                   ("Car", 1.5, 1.6, 4.0, 0.0, 1.65, 29.73, -np.pi / 2, 2)],
        "000001": [("Car", 1.5, 1.6, 4.0, -3.5, 1.65, 15.0, -np.pi / 2, 0),
                   ("Cyclist", 1.7, 0.6, 1.8, 4.0, 1.65, 25.0, -np.pi / 2, 1)],
        "000002": [("Misc", 3.8, 2.5, 12.0, 0.0, 1.65, 9.73, -np.pi / 2, 0),
                   ("Van", 2.0, 1.9, 5.0, 0.0, 1.65, 29.73, -np.pi / 2, 2),
                   ("Pedestrian", 1.8, 0.6, 0.8, -6.0, 1.65, 15.0, 0.0, 0)],
        "000003": [],
    }
    for fid, objs in frames.items():
        arr = np.array([o[1:8] for o in objs], dtype=np.float64).reshape(-1, 7)
        label = write_labels(split / "label_2" / f"{fid}.txt", [o[0] for o in objs], arr[:, :3], arr[:, 3:6],
                             arr[:, 6], occluded=[o[8] for o in objs])
        with open(label, "a") as f:
            f.write(DONTCARE)
        write_calib(split / "calib" / f"{fid}.txt", CALIB)
    return root


def test_labels_every_object_once(tmp_path):
    root = make_kitti_tree(tmp_path / "kitti")
    run = label_dataset("kitti", root, tmp_path / "out.csv")
    assert run.frames_labelled == 4 and run.frames_skipped == 0
    assert [(r["frame"], r["type"]) for r in run.rows] == [
        ("000000", "Truck"), ("000000", "Car"), ("000001", "Car"), ("000001", "Cyclist"),
        ("000002", "Misc"), ("000002", "Van"), ("000002", "Pedestrian"),
    ]
    vis = {(r["frame"], r["type"]): r["visibility"] for r in run.rows}
    assert vis[("000000", "Car")] == 0.0 and vis[("000002", "Van")] == 0.0  # hidden by the truck / the trailer
    assert vis[("000000", "Truck")] == 1.0 and vis[("000001", "Car")] == 1.0
    assert read_rows(run.path) == run.rows  # the file holds exactly the rows, floats exact
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_resumes_where_it_stopped(tmp_path):
    root = make_kitti_tree(tmp_path / "kitti")
    out = tmp_path / "out.csv"
    first = label_dataset("kitti", root, out, limit=2, checkpoint_every=1)
    assert first.frames_labelled == 2 and {r["frame"] for r in read_rows(out)} == {"000000", "000001"}
    second = label_dataset("kitti", root, out)
    assert second.frames_skipped == 2 and second.frames_labelled == 2  # frames 2 and 3 (3 has no objects)
    assert second.rows == label_dataset("kitti", root, tmp_path / "fresh.csv").rows
    third = label_dataset("kitti", root, out)
    assert third.frames_labelled == 1 and third.rows == second.rows  # only the empty frame again


def test_bad_outputs_and_roots_are_named(tmp_path):
    root = make_kitti_tree(tmp_path / "kitti")
    with pytest.raises(ValueError, match=r"out.txt: the output must end in .csv or .parquet"):
        label_dataset("kitti", root, tmp_path / "out.txt")
    if importlib.util.find_spec("pyarrow") is None:
        with pytest.raises(ValueError, match="Parquet needs pyarrow"):
            label_dataset("kitti", root, tmp_path / "out.parquet")
    else:
        run = label_dataset("kitti", root, tmp_path / "out.parquet")
        assert read_rows(run.path) == run.rows
    with pytest.raises(ValueError, match="no label_2 folder"):
        label_dataset("kitti", tmp_path, tmp_path / "a.csv")
    with pytest.raises(ValueError, match="format 'waymo'"):
        label_dataset("waymo", root, tmp_path / "a.csv")
    bad = tmp_path / "bad.csv"
    bad.write_text("frame,visibility\n1,2\n")
    with pytest.raises(ValueError, match=r"bad.csv, line 1: not a simvis label file"):
        label_dataset("kitti", root, bad)
    run = label_dataset("kitti", root, tmp_path / "ok.csv")
    with open(tmp_path / "ok.csv", newline="") as f:
        table = list(csv.reader(f))
    table[3][COLUMNS.index("visibility")] = "abc"
    with open(tmp_path / "ok.csv", "w", newline="") as f:
        csv.writer(f, lineterminator="\n").writerows(table)
    with pytest.raises(ValueError, match=r"ok.csv, line 4, column 'visibility': 'abc' is not a number"):
        read_rows(tmp_path / "ok.csv")
    # a broken label file is named with its line
    label = root / "training" / "label_2" / "000001.txt"
    label.write_text(label.read_text() + "Car 0 0 0 0 0 10 10 1 1 1 0 1\n")
    with pytest.raises(ValueError, match=r"000001.txt, line 4: 13 fields"):
        label_dataset("kitti", root, tmp_path / "new.csv")
    assert len(run.rows) == 7


def test_rows_need_every_column(tmp_path):
    with pytest.raises(ValueError, match=r"row 0: missing column\(s\)"):
        write_rows(tmp_path / "x.csv", [{"frame": "1"}])
    assert len(COLUMNS) == len(set(COLUMNS))


def test_summary_groups_by_the_datasets_levels():
    rows = [{"dataset_level": k, "visibility": v} for k, v in [(0, 1.0), (0, 0.9), (2, 0.0), (2, 0.5), (7, 0.3)]]
    table = summary_table(rows, "KITTI occluded", {0: "fully visible", 1: "partly", 2: "largely occluded"})
    lines = table.splitlines()
    assert lines[2].startswith("| 0 fully visible | 2 | 0.950 | 0.950 |")
    assert lines[3] == "| 1 partly | 0 |" + " - |" * 9
    assert lines[4].startswith("| 2 largely occluded | 2 | 0.250 |") and "| 50 % | 50 % | 50 % | 0 % | 0 % |" in lines[4]
    assert lines[5].startswith("| other | 1 |") and lines[6].startswith("| all | 5 |")


def test_command_line_prints_the_summary(tmp_path):
    root = make_kitti_tree(tmp_path / "kitti")
    out = tmp_path / "labels.csv"
    cmd = [sys.executable, str(ROOT / "scripts" / "label_dataset.py"), "--format", "kitti", "--root", str(root),
           "--out", str(out), "--no-progress"]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "7 objects; 4 frames labelled now, 0 already there" in res.stdout
    assert dataset_summary("kitti", read_rows(out)) in res.stdout
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120)
    assert "1 frames labelled now, 3 already there" in res.stdout
    bad_out = tmp_path / ("x.parquet" if importlib.util.find_spec("pyarrow") is None else "x.txt")
    res = subprocess.run(cmd[:-3] + ["--out", str(bad_out), "--no-progress"], capture_output=True, text=True, env=env)
    assert res.returncode == 2 and "label_dataset:" in res.stderr and "Traceback" not in res.stderr


# ---------------------------------------------------------------------------------------------- nuScenes


def test_nuscenes_box_conversion_without_the_devkit():
    from simvis.datasets.nuscenes import box_from_devkit

    # nuScenes' wlh is width, length, height; simvis' dx is the length along the heading
    np.testing.assert_allclose(box_from_devkit([1, 2, 3], [2.0, 5.0, 1.5], 0.3), [1, 2, 3, 5.0, 2.0, 1.5, 0.3])
    assert box_from_devkit([0, 0, 0], [1, 1, 1], 4.0)[6] == pytest.approx(4.0 - 2 * np.pi)


def test_nuscenes_without_a_version_folder_names_it(tmp_path):
    # the tables are read without the devkit (tests/test_nuscenes.py has the database and the devkit cross-check)
    with pytest.raises(ValueError, match=r"no v1.0-mini folder"):
        label_dataset("nuscenes", tmp_path, tmp_path / "nu.csv")


def test_one_sensor_per_output_file(tmp_path):
    root = make_kitti_tree(tmp_path / "kitti")
    out = tmp_path / "out.csv"
    run = label_dataset("kitti", root, out, sensor="camera")
    assert {r["sensor"] for r in run.rows} == {"camera"}
    with pytest.raises(ValueError, match=r"holds visibility seen from \['camera'\]"):
        label_dataset("kitti", root, out)


def test_batched_labelling_equals_frame_by_frame(tmp_path):
    from simvis.datasets.kitti_frames import label_paths
    from simvis.datasets.kitti_visibility import iter_frames, label_frame

    root = make_kitti_tree(tmp_path / "kitti")
    for batch in (1, 3, 64):
        got = list(iter_frames(root, batch=batch))
        assert [fid for fid, _ in got] == ["000000", "000001", "000002", "000003"]
        for fid, rows in got:
            assert rows == label_frame(*label_paths(root, fid))
    assert [fid for fid, _ in iter_frames(root, skip={"000001"}, batch=2)] == ["000000", "000002", "000003"]


# ------------------------------------------------------------------- output safety (issue 29, item 1)


def _label_script():
    from agents.commands import label  # scripts/label_dataset.py is a thin front-end over it

    return label


@pytest.mark.parametrize("limit", [0, -2])
def test_a_limit_below_1_is_refused(limit, tmp_path, capsys):
    root = make_kitti_tree(tmp_path / "kitti")
    with pytest.raises(ValueError, match=rf"limit = {limit}: must be an integer >= 1"):
        label_dataset("kitti", root, tmp_path / "a.csv", limit=limit)
    with pytest.raises(SystemExit) as e:
        _label_script().main(["--format", "kitti", "--root", str(root), "--out", str(tmp_path / "a.csv"),
                              "--limit", str(limit)])
    assert e.value.code == 2 and f"--limit must be an integer >= 1, got {limit}" in capsys.readouterr().err
    assert not (tmp_path / "a.csv").exists()


@pytest.mark.parametrize("out", ["/proc/simvis-x/labels.csv", "FOLDER"])
def test_an_unwritable_output_is_named_before_any_frame(out, tmp_path, monkeypatch):
    import simvis.datasets.labeling as labeling

    root = make_kitti_tree(tmp_path / "kitti")
    monkeypatch.setattr(labeling, "_frames", lambda *a: pytest.fail("labelling started"))
    if out == "FOLDER":  # a folder named like a file
        out = tmp_path / "x.csv"
        out.mkdir()
    with pytest.raises(ValueError, match=str(out)):
        label_dataset("kitti", root, out)


@pytest.mark.parametrize("wrapped", [False, True])
def test_ctrl_c_keeps_the_labelled_frames_and_says_where(wrapped, tmp_path):
    """KeyboardInterrupt (or the SystemError numba wraps it in) after 2 frames: the 2 are written, one line
    names the frame, a rerun labels only the rest; a stale temporary file of a killed rewrite is removed."""
    from simvis.datasets.labeling import LabelInterrupted

    root = make_kitti_tree(tmp_path / "kitti")
    out = tmp_path / "labels.csv"
    stale = tmp_path / ".labels.csv.abc123.tmp"
    stale.write_text("half a rewrite")

    def ctrl_c_after_2(frames, total):
        for k, frame in enumerate(frames):
            if k == 2:
                try:
                    raise KeyboardInterrupt
                except KeyboardInterrupt:
                    if wrapped:
                        raise SystemError("_numba_unpickle returned a result with an exception set") from None
                    raise
            yield frame

    with pytest.raises(LabelInterrupted) as e:
        label_dataset("kitti", root, out, progress=ctrl_c_after_2)
    assert str(e.value) == "interrupted at frame 2; rerun to resume"
    assert {r["frame"] for r in read_rows(out)} == {"000000", "000001"} and not stale.exists()
    rest = label_dataset("kitti", root, out)
    assert rest.frames_skipped == 2 and rest.rows == label_dataset("kitti", root, tmp_path / "fresh.csv").rows


def test_the_command_line_says_the_one_line_on_ctrl_c(tmp_path, monkeypatch, capsys):
    import simvis.datasets.labeling as labeling

    root = make_kitti_tree(tmp_path / "kitti")

    def interrupted(*a, **k):
        raise labeling.LabelInterrupted(3, tmp_path / "a.csv")

    monkeypatch.setattr(labeling, "label_dataset", interrupted)
    code = _label_script().main(["--format", "kitti", "--root", str(root), "--out", str(tmp_path / "a.csv")])
    assert code == 130 and capsys.readouterr().err == "interrupted at frame 3; rerun to resume\n"


def test_a_binary_input_or_output_file_is_named(tmp_path):
    root = make_kitti_tree(tmp_path / "kitti")
    label = root / "training" / "label_2" / "000001.txt"
    label.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00")
    with pytest.raises(ValueError, match=r"000001.txt: not a text file \(labels\): byte 0x89 at offset 0"):
        label_dataset("kitti", root, tmp_path / "a.csv")
    calib = root / "training" / "calib" / "000000.txt"
    calib.write_bytes(b"P0: \xff\xfe")
    with pytest.raises(ValueError, match=r"000000.txt: not a text file \(calibration\)"):
        label_dataset("kitti", root, tmp_path / "b.csv")
    out = tmp_path / "c.csv"
    out.write_bytes(b"\x00\xff binary")
    with pytest.raises(ValueError, match=r"c.csv: not a text file \(label file\)"):
        label_dataset("kitti", root, out)
