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


def _frame(boxes, occluders, shard, labels=None):
    gt = _gt(boxes, occluders, labels)
    return {"boxes": gt["boxes"], "labels": gt["labels"], "visibility": gt["visibility"],
            "num_points": np.full(len(gt["boxes"]), 20), "occluders": np.asarray(occluders, float).reshape(-1, 7),
            "sensor_height": ORIGIN[2], "shard": shard}


def _two_scenarios():
    """A validation and a test split: a car half hidden by a building (left turn), a car behind a car (highway)."""
    front = [12.0, 1.0, 0.8, 4.5, 1.9, 1.6, 0.0]
    f1 = _frame([CAR], [HALF_BUILDING], "left-turn-v0_d2_s200000.npz")
    f2 = _frame([front, CAR], [], "highway-fast-v0_d2_s200001.npz")
    p1 = _pred([CAR], [0], [0.9], [0.45])
    p2 = _pred([front, CAR], [0, 0], [0.9, 0.8], [1.0, 0.9])
    return {"val": [f1, f2], "test": [f1, f2]}, {"val": [p1, p2], "test": [p1, p2]}


def test_scenario_of_frames_per_scenario_and_header():
    from simvis.detect.scenario_data import frames_per_scenario, scenario_of
    from simvis.detect.scenarios import metrics_header

    assert scenario_of("highway-fast-v0+parked25_d3_s200001.npz") == "highway-fast-v0+parked25"
    frames, _ = _two_scenarios()
    assert frames_per_scenario(frames["test"]) == {"highway-fast-v0": 1, "left-turn-v0": 1}
    h = metrics_header(frames, "data/x", CLASSES)
    assert h["frames"] == {"data": "data/x", "val": 2, "test": 2,
                           "test_per_scenario": {"highway-fast-v0": 1, "left-turn-v0": 1}}
    assert h["range_bins"] == ["0-20 m", "20-40 m", "40-60 m", ">= 60 m"] and h["unlabeled_min"] == UNLABELED_MIN


def test_evaluate_scenario_model_on_hand_built_frames():
    """The library behind scripts/evaluate_detector_scenarios.py: every setting, the head beats the algorithm
    exactly where the building hides the car, and the no-head model gets no head columns."""
    from simvis.detect import Detector, DetectorConfig
    from simvis.detect.scenarios import OPERATING_THRESHOLD, evaluate_scenario_model

    frames, preds = _two_scenarios()
    det = Detector(DetectorConfig())
    m = evaluate_scenario_model(det, "m.pt", frames, preds)
    assert list(m) == ["model", "meta", "has_vis_head", "threshold_search", "ap", "visibility"]
    assert set(m["ap"]["test"]) == {"all", "highway-fast-v0", "left-turn-v0"}
    assert m["ap"]["test"]["all"]["n_gt"] == {"car": 3, "truck": 0, "motorcycle": 0}
    assert list(m["visibility"]) == ["chosen_official", "operating_official", "chosen_iou0.5", "operating_iou0.5"]
    vis = m["visibility"]["operating_iou0.5"]
    assert vis["score_threshold"] == OPERATING_THRESHOLD and vis["iou_thresholds"] == {c: 0.5 for c in CLASSES}
    unl = vis["errors"]["unlabeled"]["all"]
    truth = frames["test"][0]["visibility"][0]
    assert unl["n"] == 1 and unl["head"] == pytest.approx(abs(0.45 - truth))
    assert unl["algorithm"] == pytest.approx(1.0 - truth)
    d = vis["algorithm_minus_head"]
    assert d["unlabelled-occluded, left-turn-v0"]["mean"] == pytest.approx((1.0 - truth) - abs(0.45 - truth))
    assert d["all"]["n"] == 3 and d["all"]["groups"] == 2  # groups: the test shards (episodes)
    assert set(m["threshold_search"]["official"]) == {"0.10", "0.15", "0.20", "0.25", "0.30", "0.35", "0.40",
                                                       "0.50", "0.60"}
    assert vis["recall"]["all"]["all"] == {"n": 3, "recall": 1.0}
    no_head = Detector(DetectorConfig(vis_head=False))
    m2 = evaluate_scenario_model(no_head, "n.pt", frames, preds)
    assert not m2["has_vis_head"] and "algorithm_minus_head" not in m2["visibility"]["chosen_official"]
    with pytest.raises(ValueError, match="2 frames but 1 predictions"):
        evaluate_scenario_model(det, "m.pt", frames, {"val": preds["val"][:1], "test": preds["test"]})
    with pytest.raises(ValueError, match="'val' and 'test'"):
        evaluate_scenario_model(det, "m.pt", {"test": frames["test"]}, {"test": preds["test"]})


def test_summary_markdown_has_every_section():
    from simvis.detect import Detector, DetectorConfig
    from simvis.detect.scenario_report import summary_markdown
    from simvis.detect.scenarios import evaluate_scenario_model, metrics_header

    frames, preds = _two_scenarios()
    metrics = {**metrics_header(frames, "data/x", CLASSES), "models": {
        "with": evaluate_scenario_model(Detector(DetectorConfig()), "m.pt", frames, preds),
        "without": evaluate_scenario_model(Detector(DetectorConfig(vis_head=False)), "n.pt", frames, preds)}}
    text = summary_markdown(metrics)
    assert text.count("## with (`m.pt`)") == 1 and text.count("## without (`n.pt`)") == 1
    assert text.count("### Visibility AE on true positives") == 8 and text.count("Goal (head AE") == 4
    assert "Frames per scenario (test): highway-fast-v0 1, left-turn-v0 1" in text
    assert sum(line.startswith("| with |") for line in text.splitlines()) == 4
    assert "| unlabelled-occluded | all | 1 |" in text
    # validation chose the operating point itself: that setting is reported once, and says so
    vis = metrics["models"]["with"]["visibility"]
    vis["chosen_official"] = {**vis["operating_official"], "which": "chosen"}
    text = summary_markdown(metrics)
    assert text.count("### Visibility AE on true positives") == 7
    assert sum(line.startswith("| with |") for line in text.splitlines()) == 3
    assert text.count("(chosen on validation, also the detector perception's operating point)") == 1


def test_cached_predictions_hit_and_miss(tmp_path):
    import os

    from simvis.detect import Detector, DetectorConfig
    from simvis.detect.scenario_data import cached_predictions

    det = Detector(DetectorConfig())
    det.save(tmp_path / "m.pt")
    frames = [{"points": np.array([[10.0, 0.0, 0.5], [10.2, 0.3, 0.9]], np.float32)}]
    first = cached_predictions(det, tmp_path / "m.pt", frames, "val", tmp_path / "c", tmp_path, progress=False)
    assert "visibility" in first[0]
    again = cached_predictions(None, tmp_path / "m.pt", frames, "val", tmp_path / "c", tmp_path)
    assert np.array_equal(again[0]["scores"], first[0]["scores"])
    st = (tmp_path / "m.pt").stat()
    os.utime(tmp_path / "m.pt", ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # a retrained model: a miss
    with pytest.raises(ValueError, match="no cache file"):
        cached_predictions(None, tmp_path / "m.pt", frames, "val", tmp_path / "c", tmp_path)
    assert len(list((tmp_path / "c").glob("m_val_*.pkl"))) == 1


def test_load_split_names_the_missing_directory_and_caps_frames(tmp_path):
    from simvis.detect.scenario_data import FRAME_KEYS, load_split
    from simvis.lidar import VLP16
    from simvis.lidar_dataset import make_frame, write_shard

    with pytest.raises(FileNotFoundError, match="no shards at .*val"):
        load_split(tmp_path, "val")
    fr = [make_frame([CAR], [0], occluders=[HALF_BUILDING], pattern=VLP16, rng=i) for i in range(3)]
    write_shard(tmp_path / "val" / "left-turn-v0_d2_s100000.npz", fr)
    frames = load_split(tmp_path, "val", point_range=(-32, -14.4, -1, 64, 14.4, 4), max_frames=2, progress=False)
    assert len(frames) == 2 and set(frames[0]) == set(FRAME_KEYS)
    assert frames[0]["shard"] == "left-turn-v0_d2_s100000.npz" and len(frames[0]["occluders"]) == 1
    assert len(load_split(tmp_path, "val", progress=False)) == 3
    with pytest.raises(ValueError, match="max_frames"):
        load_split(tmp_path, "val", max_frames=-1)


def test_fused_takes_the_building_from_the_head_and_the_vehicle_shadow_from_the_algorithm():
    """Two cars, each hidden by a different kind of occluder: the first by a building only the head can know
    of, the second by a detected car in front whose shadow the head gets wrong. min(head, algorithm) is right on
    both, where each alone is wrong on one."""
    front = [12.0, -5.0, 0.8, 4.5, 1.9, 1.6, 0.0]
    behind = [24.0, -10.0, 0.8, 4.5, 1.9, 1.6, 0.0]
    gt = _gt([CAR, front, behind], [HALF_BUILDING])
    v = gt["visibility"]
    assert v[0] == pytest.approx(0.5, abs=0.03) and v[2] < 0.9 and v[1] == pytest.approx(1.0)
    # the head: right about the building, blind to the front car's shadow on the car behind it
    pred = _pred([CAR, front, behind], [0, 0, 0], [0.9, 0.9, 0.9], [v[0], 1.0, 1.0])
    r = frame_records(gt, pred, [HALF_BUILDING], ORIGIN, CLASSES, score_threshold=0.3)
    by_gt = {int(g): i for i, g in enumerate(r["gt_index"])}
    car, back = by_gt[0], by_gt[2]
    assert r["algorithm"][car] == 1.0 and r["head"][back] == 1.0  # each alone is wrong once
    assert r["fused"][car] == pytest.approx(v[0]) and r["fused"][back] == pytest.approx(v[2])
    tp = collect([gt], [pred], [[HALF_BUILDING]], [ORIGIN], ["s"], CLASSES, 0.3)["tp"]
    e = error_tables(tp, {c: 1.0 for c in CLASSES}, CLASSES)["all"]
    assert e["fused"] == pytest.approx(0.0, abs=1e-9) and e["fused_bias"] == pytest.approx(0.0, abs=1e-9)
    assert e["head"] > 0.02 and e["algorithm"] > 0.1
    # both errors are overstatements: the signed error equals the absolute one
    assert e["head_bias"] == pytest.approx(e["head"]) and e["algorithm_bias"] == pytest.approx(e["algorithm"])


def test_fused_visibility_refuses_mismatched_shapes():
    from simvis.detect.scenarios import fused_visibility

    with pytest.raises(ValueError, match=r"head has shape \(2,\), algorithm \(3,\)"):
        fused_visibility([0.1, 0.2], [0.1, 0.2, 0.3])


def test_head_differences_compares_any_two_columns():
    from simvis.detect.scenarios import head_differences

    tp = {"truth": np.array([0.5, 0.6]), "head": np.array([0.7, 0.6]), "fused": np.array([0.5, 0.6]),
          "algorithm": np.array([1.0, 0.6]), "unlabeled": np.array([0.0, 0.0]),
          "scenario": np.array(["a", "a"], dtype=object)}
    d = head_differences(tp, ["e1", "e2"], worse="head", better="fused")
    assert d["all"]["mean"] == pytest.approx(0.1)  # (0.2 + 0) / 2
    with pytest.raises(KeyError, match="no column 'nope'"):
        head_differences(tp, ["e1", "e2"], worse="nope")


def test_head_differences_needs_one_group_per_true_positive():
    from simvis.detect.scenarios import head_differences

    tp = {"truth": np.array([0.5]), "head": np.array([0.5]), "algorithm": np.array([1.0]),
          "unlabeled": np.array([0.5]), "scenario": np.array(["a"], dtype=object)}
    with pytest.raises(ValueError, match="1 true positives but 2 groups"):
        head_differences(tp, ["e1", "e2"])


def _run(script, args, timeout=600):
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / script), *args], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, f"{script} failed:\n{r.stdout[-2000:]}\n{r.stderr[-4000:]}"
    return r


@pytest.mark.usefixtures("one_torch_thread")
def test_mixed_dataset_and_scenario_evaluation_end_to_end(tmp_path, run_script):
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
    from simvis.lidar_dataset import load_shards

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
    # in-process (conftest.run_script: no second interpreter start with torch); the dataset script above stays a
    # subprocess, its episodes run in forked workers
    code, stdout, err = run_script("evaluate_detector_scenarios.py", "--model", f"tiny={tmp_path / 'm.pt'}", "--data",
                                   data, "--cache", tmp_path / "cache", "--out", out)
    assert code == 0, f"evaluate_detector_scenarios.py failed:\n{stdout[-2000:]}\n{err[-4000:]}"
    m = json.loads((out / "metrics.json").read_text())
    assert m["frames"]["test_per_scenario"].keys() == {"intersection-fast-v0", "left-turn-v0",
                                                       "highway-fast-v0+parked20"}
    ent = m["models"]["tiny"]
    assert set(ent["ap"]["test"]) == {"all", "intersection-fast-v0", "left-turn-v0", "highway-fast-v0+parked20"}
    assert set(ent["visibility"]) == {"chosen_official", "operating_official", "chosen_iou0.5", "operating_iou0.5"}
    assert ent["visibility"]["chosen_official"]["score_threshold"] in (0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.5, 0.6)
    assert ent["visibility"]["operating_iou0.5"]["iou_thresholds"] == {c: 0.5 for c in CLASSES}
    assert "## tiny" in (out / "summary.md").read_text()
