"""Smoke tests of scripts/record_video.py and scripts/bench_env.py at tiny sizes (no timing asserted)."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import imageio.v3 as iio
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def test_record_video_writes_gif(tmp_path):
    rec = _load("record_video")
    out = rec.main(["--env", "simvis/highway-fast-v0", "--steps", "3", "--out", str(tmp_path / "ep.gif"),
                    "--config", '{"vehicles_count": 6}'])
    frames = iio.imread(out, index=None)
    assert frames.shape[0] == 4 and frames.shape[-1] in (3, 4)
    assert frames.std() > 0  # not a blank (black) video
    assert [p.name for p in tmp_path.iterdir()] == ["ep.gif"]  # no temporary left behind


def test_bench_env_writes_json(tmp_path):
    bench = _load("bench_env")
    out = tmp_path / "bench.json"
    bench.main(["--ids", "simvis/highway-fast-v0", "--episodes", "1", "--steps", "2", "--occlusion-steps", "0",
                "--out", str(out)])
    data = json.loads(out.read_text())
    (row,) = data["step"]
    assert row["id"] == "simvis/highway-fast-v0" and row["bare_id"] == "highway-fast-v0"
    assert min(row["steps"].values()) >= 1
    assert row["ratio_same_traffic"] == pytest.approx(row["same_traffic_ms"] / row["bare_ms"])
    assert row["ratio_mix"] == pytest.approx(row["mix_ms"] / row["bare_ms"])
