"""The video writer and the env benchmark at tiny sizes (no timing asserted), and their scripts' front-ends."""

from __future__ import annotations

import json

import imageio.v3 as iio
import pytest

from envs.bench import bench_step
from envs.video import check_out, record, write_video


def test_record_video_writes_gif(tmp_path):
    frames, ended = record("simvis/highway-fast-v0", 0, 3, "idle", {"vehicles_count": 6})
    assert ended is None
    out = write_video(frames, check_out(tmp_path / "ep.gif"), fps=2.0)
    frames = iio.imread(out, index=None)
    assert frames.shape[0] == 4 and frames.shape[-1] in (3, 4)
    assert frames.std() > 0  # not a blank (black) video
    assert [p.name for p in tmp_path.iterdir()] == ["ep.gif"]  # no temporary left behind


def test_record_video_refuses_a_bad_out_before_simulating(tmp_path, run_script):
    # scripts/record_video.py in-process (conftest.run_script): its exit code and stderr as a subprocess gives them
    for bad, message in [("ep.txt", "expected a .gif or .mp4"), ("f/ep.gif", "cannot create the folder")]:
        if bad.startswith("f/"):
            (tmp_path / "f").write_text("a file where a folder should be")
        code, _, err = run_script("record_video.py", "--out", tmp_path / bad)
        assert code != 0 and message in err
        assert "Traceback" not in err
    assert [p.name for p in tmp_path.iterdir()] == ["f"]  # nothing written: refused before simulating


def test_record_video_says_why_an_episode_ended_early(tmp_path):
    frames, ended = record("simvis/highway-fast-v0", 0, 60, "random", {"vehicles_density": 3.0})
    assert ended is not None and "at step" in ended
    assert len(frames) < 61


def test_bench_step_row():
    row = bench_step("simvis/highway-fast-v0", episodes=1, steps=2, seed=0)
    assert row["id"] == "simvis/highway-fast-v0" and row["bare_id"] == "highway-fast-v0"
    assert min(row["steps"].values()) >= 1
    assert row["ratio_same_traffic"] == pytest.approx(row["same_traffic_ms"] / row["bare_ms"])
    assert row["ratio_mix"] == pytest.approx(row["mix_ms"] / row["bare_ms"])


def test_bench_env_script_writes_json(tmp_path, run_script):
    out = tmp_path / "bench.json"
    code, _, err = run_script(
        "bench_env.py", "--ids", "simvis/highway-fast-v0", "--episodes", "1", "--steps", "2", "--occlusion-steps",
        "0", "--fast-ids", "simvis/highway-fast-v0", "--fast-episodes", "1", "--fast-steps", "2", "--out", out)
    assert code == 0, err[-2000:]
    result = json.loads(out.read_text())
    (row,) = result["step"]
    assert row["id"] == "simvis/highway-fast-v0"
    (fast,) = result["fast_traffic"]  # every section runs by default, each at the size its flags give
    assert fast["id"] == "simvis/highway-fast-v0" and fast["steps"]["on"] == 2
