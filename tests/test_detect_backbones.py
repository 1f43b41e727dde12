"""The two-backbone table (simvis.detect.backbone_report, scripts/evaluate_detector_backbones.py) on hand-made
metrics, and the head-cost timing (simvis.detect.timing.head_cost_times, scripts/bench_detector_head.py)."""

import importlib.util
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from simvis.detect import Detector, DetectorConfig
from simvis.detect.backbone_report import backbone_table, table_markdown
from simvis.detect.timing import head_cost_times, head_stage_times

ROOT = Path(__file__).resolve().parents[1]
CLASSES = ["car", "truck"]


def _cell(n, head, alg):
    return {"n": n, "head": head, "algorithm": alg}


def _model(bev, d3, r11_bev, r11_3d, head_ae, alg_ae, has_head=True, steps=1000):
    levels = {f"v{i}": _cell(10 * i, head_ae + i / 100, alg_ae + i / 100) for i in range(1, 5)}
    errors = {"class": {"car": _cell(30, head_ae, alg_ae), "truck": _cell(0, float("nan"), float("nan"))},
              "level": levels, "levels_2_3": _cell(50, head_ae + 0.5, alg_ae + 0.5), "all": _cell(100, head_ae, alg_ae)}
    return {"model": "m.pt", "meta": {"steps": steps}, "has_vis_head": has_head,
            "ap": {"test": {"all": {"map": {"bev": bev, "3d": d3}, "map_r11": {"bev": r11_bev, "3d": r11_3d}}}},
            "visibility": {"operating_official": {"score_threshold": 0.3, "errors": errors}}}


def _entries():
    return [{"backbone": "pillar", "seed": "0", "with": _model(50.0, 40.0, 51.0, 42.0, 0.02, 0.01),
             "without": _model(56.0, 49.0, 57.0, 50.0, float("nan"), 0.03, has_head=False)},
            {"backbone": "pillar", "seed": "1", "with": _model(51.0, 41.0, 52.0, 43.0, 0.04, 0.05),
             "without": _model(54.0, 46.0, 55.0, 47.0, float("nan"), 0.06, has_head=False)},
            {"backbone": "voxel", "seed": "0", "with": _model(60.0, 50.0, 61.0, 52.0, 0.02, 0.01),
             "without": _model(59.0, 51.0, 60.0, 51.0, float("nan"), 0.03, has_head=False)}]


def test_table_costs_spreads_and_ae_by_hand():
    t = backbone_table(_entries(), CLASSES)
    r0, r1, v0 = t["rows"]
    assert r0["cost"] == {"r40_bev": 6.0, "r40_3d": 9.0, "r11_bev": 6.0, "r11_3d": 8.0}  # without - with
    assert r1["cost"] == {"r40_bev": 3.0, "r40_3d": 5.0, "r11_bev": 3.0, "r11_3d": 4.0}
    assert v0["cost"]["r40_bev"] == -1.0  # the head can also gain
    p = t["backbones"]["pillar"]
    assert p["cost_mean"]["r40_bev"] == 4.5 and p["cost_mean"]["r40_3d"] == 7.0
    assert p["spread_bev"] == {"with": 1.0, "without": 2.0} and p["seeds_agree"]  # within 2 points
    assert p["cost_bev_range"] == [3.0, 6.0] and "spread_bev" not in t["backbones"]["voxel"]
    # the paired interval of the mean cost by hand: costs 6 and 3, mean 4.5, s.e. 1.5, t(0.975, 1 d.f.) = 12.7062
    assert p["cost_bev_interval"] == pytest.approx([4.5 - 12.7062 * 1.5, 4.5 + 12.7062 * 1.5], abs=1e-3)
    assert not p["interval_narrow"]
    # AE: the head and the algorithm of the with-head model, the algorithm of the no-head model
    a = r0["ae"]
    assert a["head"]["car"] == 0.02 and a["algorithm"]["car"] == 0.01 and a["algorithm, no-head model"]["car"] == 0.03
    assert a["head"]["v3"] == pytest.approx(0.05) and a["head"]["levels_2_3"] == pytest.approx(0.52)
    assert a["head"]["n_v3"] == 30 and a["head"]["n_all"] == 100
    assert math.isnan(a["head"]["truck"]) and a["head"]["n_truck"] == 0  # an empty class is "-"
    text = table_markdown(t)
    assert "| pillar | 0 | **head's cost** (without - with) | +6.0 / +9.0 | +6.0 / +8.0 |" in text
    assert ("| pillar | mean of 2 | head's cost; seeds' spread BEV R40: with 1.0, without 2.0 (within 2); the cost's "
            "paired 95 % interval BEV R40 [-14.6, +23.6] (NOT narrower than 2) |") in text
    assert "| voxel | 0 | head | 0.020 (30) | - (0) |" in text


def test_timing_columns_come_from_the_bench():
    bench = {"load_before": [3.0], "load_after": [4.0], "models": {"voxel": {
        "frames": 60, "passes": 3, "head_cpu_ms": 0.4, "head_cpu_ms_iqr": [-1.0, 2.0], "algorithm_cpu_ms": 2.5,
        "ways": {"with head": {"cpu_ms_median": 170.0}, "head skipped": {"cpu_ms_median": 169.5}},
        "head_stage": {"head_cpu_ms": 0.21, "head_cpu_ms_iqr": [0.2, 0.25]}}}}
    t = backbone_table(_entries(), CLASSES, bench)
    assert "timing" not in t["backbones"]["pillar"] and t["backbones"]["voxel"]["timing"]["head_alone_cpu_ms"] == 0.21
    assert "| voxel | 60 x 3 | 170.0 | 169.5 | +0.40 [-1.00, +2.00] | +0.210 [+0.200, +0.250] | +2.50 | 3.0 / 4.0 |" \
        in table_markdown(t)


def test_seeds_further_apart_than_two_points_are_flagged():
    e = _entries()
    e[1]["without"]["ap"]["test"]["all"]["map"]["bev"] = 68.7
    p = backbone_table(e, CLASSES)["backbones"]["pillar"]
    assert not p["seeds_agree"] and p["spread_bev"]["without"] == pytest.approx(12.7)
    assert "(NOT within 2)" in table_markdown(backbone_table(e, CLASSES))


def test_the_cost_interval_narrows_with_seeds_that_agree_on_it():
    # four seeds whose costs are 3.0, 3.2, 2.9, 3.1: mean 3.05, s.d. 0.1291, s.e. 0.06455, t(0.975, 3) = 3.1824
    e = _entries()[:2] * 2
    e = [dict(x, seed=str(i), without=json.loads(json.dumps(x["without"]))) for i, x in enumerate(e)]
    for x, cost in zip(e, (3.0, 3.2, 2.9, 3.1)):
        x["without"]["ap"]["test"]["all"]["map"]["bev"] = x["with"]["ap"]["test"]["all"]["map"]["bev"] + cost
    p = backbone_table(e, CLASSES)["backbones"]["pillar"]
    half = 3.1824 * 0.1291 / 2
    assert p["cost_bev_interval"] == pytest.approx([3.05 - half, 3.05 + half], abs=1e-3)
    assert p["interval_narrow"] and p["cost_mean"]["r40_bev"] == pytest.approx(3.05)


def _main(script, args, capsys):
    """The script's ``main`` in this process (no interpreter start-up): (exit code, stderr)."""
    spec = importlib.util.spec_from_file_location(f"script_{script}", ROOT / "scripts" / f"{script}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    try:
        code = mod.main(args)
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else 1
        if isinstance(e.code, str):
            print(e.code, file=sys.stderr)
    return code, capsys.readouterr().err


def test_backbone_script_writes_and_refuses_a_non_empty_out(tmp_path, capsys):
    m = {"classes": CLASSES, "models": {"W": _entries()[0]["with"], "WO": _entries()[0]["without"]}}
    (tmp_path / "metrics.json").write_text(json.dumps(m))
    out = tmp_path / "out"
    args = ["--entry", "pillar", "0", str(tmp_path / "metrics.json"), "W", "WO", "--out", str(out)]
    code, err = _main("evaluate_detector_backbones", args, capsys)
    assert code == 0, err
    assert json.loads((out / "table.json").read_text())["rows"][0]["cost"]["r40_bev"] == 6.0
    assert "+6.0 / +9.0" in (out / "table.md").read_text()
    code, err = _main("evaluate_detector_backbones", args, capsys)
    assert code == 2 and "not empty" in err and "--force" in err
    code, err = _main("evaluate_detector_backbones", [*args[:5], "NOPE", "--out", str(tmp_path / "o2")], capsys)
    assert code == 1 and "no model named 'NOPE'" in err and len(err.strip().splitlines()) == 1
    code, err = _main("evaluate_detector_backbones", [*args[:4], "WO", "W", "--out", str(tmp_path / "o3")], capsys)
    assert code == 1 and "must have the head" in err


TINY = dict(point_range=(-12.8, -6.4, -1.0, 12.8, 6.4, 4.0), vfe_channels=8, backbone_layers=(1, 1, 1),
            backbone_channels=(8, 16, 16), upsample_channels=(8, 8, 8), head_channels=16, head_hidden=8)


@pytest.mark.usefixtures("one_torch_thread")
def test_head_cost_times_ways_and_refusals():
    clouds = [np.random.default_rng(i).uniform([-12, -6, -1], [12, 6, 3], (800, 3)).astype(np.float32)
              for i in range(2)]
    det, plain = Detector(DetectorConfig(**TINY)), Detector(DetectorConfig(**TINY, vis_head=False))
    r = head_cost_times(det, clouds, plain, passes=2, warmup=0)
    assert sorted(r["ways"]) == ["algorithm", "head skipped", "no-head model", "with head"]
    assert r["frames"] == 2 and r["passes"] == 2 and len(r["pass_head_cpu_ms"]) == 2
    lo, hi = r["head_cpu_ms_iqr"]
    assert lo <= r["head_cpu_ms"] <= hi
    with pytest.raises(ValueError, match="no visibility head"):
        head_cost_times(plain, clouds)
    with pytest.raises(ValueError, match="trained without the head"):
        head_cost_times(det, clouds, det)
    with pytest.raises(ValueError, match="passes"):
        head_cost_times(det, clouds, passes=0)
    h = head_stage_times(det, clouds, repeats=2)
    assert h["frames"] == 2 and h["head_cpu_ms_iqr"][0] <= h["head_cpu_ms"] <= h["head_cpu_ms_iqr"][1]
    with pytest.raises(ValueError, match="no visibility head"):
        head_stage_times(plain, clouds)


def test_bench_head_script_refuses_bad_models_and_an_existing_out(tmp_path, capsys):
    Detector(DetectorConfig(**TINY)).save(tmp_path / "w.pt")
    Detector(DetectorConfig(**TINY, vis_head=False)).save(tmp_path / "wo.pt")
    (tmp_path / "old.json").write_text("{}")
    code, err = _main("bench_detector_head", ["--model", f"x={tmp_path / 'w.pt'}", "--out", str(tmp_path / "old.json")],
                      capsys)
    assert code == 2 and "exists" in err and "--force" in err
    code, err = _main("bench_detector_head", ["--model", f"x={tmp_path / 'wo.pt'},{tmp_path / 'w.pt'}",
                                              "--data", str(tmp_path), "--out", str(tmp_path / "b.json")], capsys)
    assert code == 1 and "has no visibility head" in err
    code, err = _main("bench_detector_head", ["--model", "x", "--out", str(tmp_path / "b.json")], capsys)
    assert code == 1 and "expected NAME=WITH_HEAD.pt" in err


def test_scenario_evaluation_refuses_to_overwrite_a_metrics_file(tmp_path, capsys):
    (tmp_path / "metrics.json").write_text("{}")
    code, err = _main("evaluate_detector_scenarios", ["--model", "x=nowhere.pt", "--out", str(tmp_path),
                                                      "--cache", str(tmp_path / "cache")], capsys)
    assert code == 2 and "holds a metrics.json" in err and "--force" in err
    assert (tmp_path / "metrics.json").read_text() == "{}"
    code, err = _main("evaluate_detector_scenarios", ["--model", "x=nowhere.pt", "--out", str(tmp_path), "--force",
                                                      "--cache", str(tmp_path / "cache")], capsys)
    assert code == 1 and "no such file nowhere.pt" in err  # past the refusal with --force


def test_residual_subset_script_refuses_an_existing_out_and_bad_thresholds(tmp_path, capsys):
    (tmp_path / "b.json").write_text("{}")
    code, err = _main("evaluate_detector_residual_subset", ["--out", str(tmp_path / "b.json")], capsys)
    assert code == 2 and "exists" in err and "--force" in err
    code, err = _main("evaluate_detector_residual_subset", ["--out", str(tmp_path / "c.json"), "--thresholds", "0.3,x"],
                      capsys)
    assert code == 1 and "--thresholds '0.3,x'" in err
