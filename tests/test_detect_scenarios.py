"""simvis.detect.scenarios (head vs the exact algorithm with unlabelled occluders) on hand-built frames, and the
mixed-dataset options of scripts/make_lidar_dataset.py and scripts/evaluate_detector_scenarios.py end to end."""

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import simvis
from simvis.detect.scenarios import (
    UNLABELED_MIN,
    background_detections,
    choose_threshold,
    class_medians,
    collect,
    error_tables,
    frame_records,
    recall_table,
    scenario_ap,
)

ROOT = Path(__file__).resolve().parents[1]
CLASSES = ("car", "truck", "motorcycle")
ORIGIN = (0.0, 0.0, 1.8)
CAR = [20.0, 0.0, 0.8, 4.5, 1.9, 1.6, 0.0]
#: A building whose right edge lies on the line of sight to the car's centre line: it hides the car's left half.
HALF_BUILDING = [15.0, 3.0, 3.0, 2.0, 6.0, 6.0, 0.0]


def _gt(boxes, occluders, labels=None):
    b = np.asarray(boxes, float).reshape(-1, 7)
    vis = simvis.visibility(b, ORIGIN, occluders=np.asarray(occluders, float).reshape(-1, 7)) if len(b) else []
    return {"boxes": b, "labels": np.zeros(len(b), np.int64) if labels is None else np.asarray(labels),
            "visibility": np.asarray(vis, float), "ignore": np.zeros(len(b), bool)}


def _pred(boxes, labels, scores, vis):
    return {"boxes": np.asarray(boxes, float).reshape(-1, 7), "labels": np.asarray(labels, np.int64),
            "scores": np.asarray(scores, float), "visibility": np.asarray(vis, float)}


def test_building_hides_half_a_car_head_right_algorithm_on_detections_wrong():
    gt = _gt([CAR], [HALF_BUILDING])
    assert gt["visibility"][0] == pytest.approx(0.5, abs=0.03)
    pred = _pred([CAR], [0], [0.9], [0.5])
    r = frame_records(gt, pred, [HALF_BUILDING], ORIGIN, CLASSES, score_threshold=0.3)
    assert r["truth"].tolist() == pytest.approx(gt["visibility"].tolist())
    assert r["algorithm"][0] == 1.0 and r["algorithm_gt"][0] == 1.0  # neither knows the building
    assert r["unlabeled"][0] == pytest.approx(1.0 - gt["visibility"][0])
    assert abs(r["head"][0] - r["truth"][0]) < 0.03
    tp = collect([gt], [pred], [[HALF_BUILDING]], [ORIGIN], ["intersection"], CLASSES, 0.3)["tp"]
    e = error_tables(tp, {c: 1.0 for c in CLASSES}, CLASSES)
    assert e["unlabeled"]["all"]["n"] == 1 and e["vehicles_only"]["all"]["n"] == 0
    assert e["unlabeled"]["level"]["v2"]["n"] == 1  # visibility 0.5: level 2 (40-60 %)
    assert e["all"]["algorithm"] == pytest.approx(1.0 - gt["visibility"][0])
    assert e["scenario"]["intersection"]["all"]["head"] == pytest.approx(abs(0.5 - gt["visibility"][0]))


def test_vehicle_occluder_known_to_the_algorithm_on_detections():
    """Where the occluder is a detected vehicle, the algorithm on detections is exact (the highway case)."""
    front = [12.0, 1.0, 0.8, 4.5, 1.9, 1.6, 0.0]
    gt = _gt([front, CAR], [])
    assert gt["visibility"][1] < 0.9
    pred = _pred([front, CAR], [0, 0], [0.9, 0.8], [1.0, 1.0])
    r = frame_records(gt, pred, np.zeros((0, 7)), ORIGIN, CLASSES, score_threshold=0.3)
    order = np.argsort(r["gt_index"])
    assert r["algorithm"][order].tolist() == pytest.approx(gt["visibility"].tolist())
    assert r["unlabeled"].tolist() == pytest.approx([0.0, 0.0], abs=1e-9)


def test_background_detection_is_dont_care_but_occludes_for_the_algorithm():
    parked = [10.0, 1.5, 1.9, 11.0, 2.5, 3.8, 0.0]  # a parked truck: a static occluder, not a target
    gt = _gt([CAR], [parked])
    assert gt["visibility"][0] < 0.9
    # the detector outputs the parked truck as a truck (score above the car's) and the car
    pred = _pred([parked, CAR], [1, 0], [0.95, 0.9], [1.0, gt["visibility"][0]])
    assert background_detections(pred["boxes"], [parked]).tolist() == [True, False]
    r = frame_records(gt, pred, [parked], ORIGIN, CLASSES, score_threshold=0.3)
    assert r["cls"].tolist() == [0]  # one true positive, the car; the truck detection is neither TP nor FP
    assert r["algorithm"][0] == pytest.approx(gt["visibility"][0])  # the truck detection hides the car
    ap = scenario_ap([gt], [pred], [[parked]], ["s"], CLASSES)
    ap_alone = scenario_ap([gt], [{k: v[1:] for k, v in pred.items()}], [[parked]], ["s"], CLASSES)
    assert ap["s"]["ap"]["bev"]["car"] == ap_alone["s"]["ap"]["bev"]["car"]
    assert ap["s"]["n_gt"]["truck"] == 0


def test_threshold_chosen_on_validation_drops_a_low_scoring_ghost():
    """A low-scoring ghost box in front of the car makes the algorithm wrong below its score."""
    ghost = [10.0, 0.0, 0.8, 4.5, 1.9, 1.6, 0.0]
    gt = _gt([CAR], [])
    pred = _pred([ghost, CAR], [0, 0], [0.2, 0.9], [1.0, 1.0])
    best, errs = choose_threshold([gt], [pred], [np.zeros((0, 7))], [ORIGIN], CLASSES, candidates=(0.1, 0.3))
    assert best == 0.3 and errs[0.1] > 0.5 and errs[0.3] == pytest.approx(0.0, abs=1e-9)


def test_medians_recall_and_unlabeled_split():
    gt1 = _gt([CAR], [HALF_BUILDING])
    gt2 = _gt([CAR, [40.0, 8.0, 0.8, 4.5, 1.9, 1.6, 0.0]], [])
    p1 = _pred([CAR], [0], [0.9], [0.4])
    p2 = _pred([CAR], [0], [0.9], [1.0])  # the second car is missed
    rec = collect([gt1, gt2], [p1, p2], [[HALF_BUILDING], np.zeros((0, 7))], [ORIGIN] * 2, ["a", "b"], CLASSES, 0.3)
    med = class_medians(rec["tp"], CLASSES)
    assert med["car"] == pytest.approx(np.median([gt1["visibility"][0], 1.0])) and med["truck"] == 1.0
    assert (rec["tp"]["unlabeled"] >= UNLABELED_MIN).tolist() == [True, False]
    rt = recall_table(rec["objects"])
    assert rt["all"]["all"] == {"n": 3, "recall": pytest.approx(2 / 3)}
    assert rt["b"]["all"]["recall"] == pytest.approx(0.5) and rt["a"]["unlabeled"]["recall"] == 1.0
    e = error_tables(rec["tp"], med, CLASSES)
    assert set(e["scenario"]) == {"a", "b"} and e["range"]["20-40 m"]["n"] == 2 and e["range"]["0-20 m"]["n"] == 0


def test_bootstrap_difference_resamples_groups():
    from simvis.detect.scenarios import bootstrap_difference

    r = bootstrap_difference([0.5] * 4 + [0.0] * 4, [0.0] * 8, [0] * 4 + [1] * 4, n_boot=500)
    assert r["mean"] == 0.25 and r["groups"] == 2 and r["lo"] == 0.0 and r["hi"] == 0.5
    assert np.isnan(bootstrap_difference([], [], [])["mean"])
    with pytest.raises(ValueError, match="groups"):
        bootstrap_difference([0.1, 0.2], [0.0, 0.0], [0])


def test_bad_input_names_the_item():
    gt = _gt([CAR], [])
    with pytest.raises(ValueError, match="occluders"):
        background_detections([CAR], [[1, 2, 3]])
    with pytest.raises(ValueError, match="1 ground-truth frames but 2 preds"):
        collect([gt], [gt, gt], [[]], [ORIGIN], ["a"], CLASSES, 0.3)


def _run(script, args, timeout=600):
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / script), *args], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, f"{script} failed:\n{r.stdout[-2000:]}\n{r.stderr[-4000:]}"
    return r


@pytest.mark.usefixtures("one_torch_thread")
def test_mixed_dataset_and_scenario_evaluation_end_to_end(tmp_path):
    data = tmp_path / "data"
    base = ["--out", str(data), "--frames", "2", "--workers", "1", "--pattern", "vlp16", "--densities", "2", "3"]
    _run("make_lidar_dataset.py", [*base, "--envs", "simvis/intersection-fast-v0", "simvis/left-turn-v0",
                                   "--frame-interval", "0.6", "--train-seeds", "1", "--val-seeds", "1",
                                   "--test-seeds", "1"])
    _run("make_lidar_dataset.py", [*base, "--envs", "simvis/highway-fast-v0", "--parked-truck-spacing", "20",
                                   "--train-seeds", "0", "--val-seeds", "1", "--test-seeds", "1"])
    names = {s: sorted(p.name for p in (data / s).glob("*.npz")) for s in ("train", "val", "test")}
    # one episode per seed for the envs without a density knob; both densities on the highway
    assert names["train"] == ["intersection-fast-v0_d2_s0.npz", "left-turn-v0_d2_s0.npz"]
    assert names["test"] == ["highway-fast-v0+parked20_d2_s200000.npz", "highway-fast-v0+parked20_d3_s200000.npz",
                             "intersection-fast-v0_d2_s200000.npz", "left-turn-v0_d2_s200000.npz"]
    rows = list(csv.DictReader((data / "frames.csv").open()))
    by_split = {s: {r["seed"] for r in rows if r["split"] == s} for s in ("train", "val", "test")}
    assert by_split == {"train": {"0"}, "val": {"100000"}, "test": {"200000"}}  # disjoint seeds
    assert {r["scenario"] for r in rows} == {"intersection-fast-v0", "left-turn-v0", "highway-fast-v0+parked20"}
    lt = [r for r in rows if r["scenario"] == "left-turn-v0" and r["split"] == "train"]
    assert [int(r["step"]) for r in lt] == [0, 3]  # 0.6 s at the left turn's 5 Hz: every 3 steps
    from simvis.dataset import load_shards

    for f in load_shards(data / "test"):
        occ = f["occluders"].astype(np.float64)
        if f["shard"].startswith("highway"):
            assert len(occ) > 0 and np.allclose(occ[:, 3:6], simvis.classes.TRUCK_SIZE, atol=1e-5)
        else:
            assert len(occ) >= 4  # the corner buildings (and the left turn's turners and parked vans)
        # labels: the exact visibility with every occluder; the occluders are never labelled boxes
        if len(f["boxes"]):
            vis = simvis.visibility(f["boxes"].astype(np.float64), (0, 0, f["sensor_height"]), ordering="depth",
                                    occluders=occ)
            near = np.hypot(f["boxes"][:, 0], f["boxes"][:, 1]) < 100
            assert np.allclose(vis[near], f["visibility"][near], atol=2e-3)
            from simvis.detect.evaluation import bev_iou

            assert not (bev_iou(f["boxes"].astype(np.float64), occ) > 0.5).any()

    from simvis.detect import Detector, DetectorConfig

    tiny = {"vfe_channels": 8, "backbone_layers": [1, 1, 1], "backbone_channels": [8, 16, 16],
            "upsample_channels": [8, 8, 8], "head_channels": 16, "head_hidden": 8}
    Detector(DetectorConfig.from_dict({**DetectorConfig().to_dict(), **tiny})).save(tmp_path / "m.pt")
    out = tmp_path / "results"
    _run("evaluate_detector_scenarios.py", ["--model", f"tiny={tmp_path / 'm.pt'}", "--data", str(data),
                                            "--cache", str(tmp_path / "cache"), "--out", str(out)])
    m = json.loads((out / "metrics.json").read_text())
    assert m["frames"]["test_per_scenario"].keys() == {"intersection-fast-v0", "left-turn-v0",
                                                       "highway-fast-v0+parked20"}
    ent = m["models"]["tiny"]
    assert set(ent["ap"]["test"]) == {"all", "intersection-fast-v0", "left-turn-v0", "highway-fast-v0+parked20"}
    assert set(ent["visibility"]) == {"chosen_official", "operating_official", "chosen_iou0.5", "operating_iou0.5"}
    assert ent["visibility"]["chosen_official"]["score_threshold"] in (0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.5, 0.6)
    assert ent["visibility"]["operating_iou0.5"]["iou_thresholds"] == {c: 0.5 for c in CLASSES}
    assert "## tiny" in (out / "summary.md").read_text()
