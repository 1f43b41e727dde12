"""The training and evaluation scripts end to end (as a user runs them, in a subprocess) on a few simulated
frames with a tiny network. The logic they front is tested through the library in the other detect tests."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from simvis.detect import Detector

pytestmark = pytest.mark.usefixtures("one_torch_thread")


ROOT = Path(__file__).resolve().parents[1]
TINY = {
    "point_range": [-25.6, -12.8, -1.0, 25.6, 12.8, 4.0], "vfe_channels": 8, "backbone_layers": [1, 1, 1],
    "backbone_channels": [8, 16, 16], "upsample_channels": [8, 8, 8], "head_channels": 16, "head_hidden": 8,
}


def _run(script, args):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / script), *args], cwd=ROOT, env=env,
                       capture_output=True, text=True)
    assert r.returncode == 0, f"{script} failed:\n{r.stdout[-2000:]}\n{r.stderr[-4000:]}"


def test_evaluate_runs_on_a_saved_model(tmp_path):
    """Fast twin of the slow end-to-end test: one evaluation of an untrained tiny model, no training run."""
    from simvis.detect import DetectorConfig

    Detector(DetectorConfig.from_dict({**DetectorConfig().to_dict(), **TINY})).save(tmp_path / "m.pt")
    out = tmp_path / "results"
    _run("evaluate_detector.py", ["--model", str(tmp_path / "m.pt"), "--without-model", "", "--synthetic", "3",
                                  "--out", str(out),
                                  "--timing-frames", "1", "--scaling-sizes", ""])
    m = json.loads((out / "metrics.json").read_text())
    assert set(m["models"]) == {"Pillars + Visibility"} and m["paths"]["Pillars + Visibility"] == str(tmp_path / "m.pt")
    assert "Official AP on the test part" in (out / "summary.md").read_text()


@pytest.mark.slow
def test_train_resume_evaluate(tmp_path):
    runs = tmp_path / "runs"
    common = ["--synthetic", "4", "--batch-size", "2", "--out", str(runs), "--config", json.dumps(TINY),
              "--threads", "1", "--ckpt-every", "1"]
    _run("train_detector.py", [*common, "--iters", "3", "--max-minutes", "1e-9"])
    for v in ("with", "without"):
        det = Detector.load(runs / v / "detector.pt")
        assert det.meta["truncated"] and det.meta["steps"] == 1 and det.config.vis_head == (v == "with")
    _run("train_detector.py", [*common, "--iters", "3", "--resume", "--export", str(tmp_path / "m.pt")])
    det = Detector.load(tmp_path / "m.pt")
    assert det.meta["steps"] == 3 and not det.meta["truncated"] and det.config.vis_head
    assert 0 <= det.meta["train_visibility_mean"]["all"] <= 1
    out = tmp_path / "results"
    _run("evaluate_detector.py", ["--model", str(tmp_path / "m.pt"), "--without-model",
                                  str(runs / "without" / "detector.pt"), "--synthetic", "6", "--out", str(out),
                                  "--threads", "1", "--timing-frames", "2", "--scaling-sizes", "3,6",
                                  "--scaling-repeats", "1"])
    m = json.loads((out / "metrics.json").read_text())
    assert set(m["models"]) == {"Pillars + Visibility", "Pillars"}
    for part in ("val", "test"):
        ap = m["models"]["Pillars"]["ap"][part]
        assert set(ap["ap"]["3d"]) == set(ap["ap_r11"]["bev"]) == {"car", "truck", "motorcycle"}
    assert m["timing"]["models"]["Pillars + Visibility"]["frames"] == 2
    assert len(m["scaling"]["n_boxes"]) == 2 and all(t > 0 for t in m["scaling"]["algorithm_ms"])
    text = (out / "summary.md").read_text()
    assert "Official AP on the test part" in text and "AP\\|R11" in text and "Load average" in text
    assert (out / "visibility_time.png").stat().st_size > 1000
