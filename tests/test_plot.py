"""The scene picture and the geometry behind it."""

from __future__ import annotations

import numpy as np
import pytest

import simvis
from simvis.occlusion import visible_regions
from simvis.plot import plot_scene
from simvis.scenes import DEFAULT_SENSOR, sample_highway_scene


def test_visible_regions_add_up_to_visibility():
    boxes, _ = sample_highway_scene()
    walls = np.array([[30.0, -9.0, 4.0, 20.0, 1.0, 8.0, 0.0]])
    r = visible_regions(boxes, DEFAULT_SENSOR, occluders=walls)
    n = len(boxes)
    total = np.bincount(r.box, weights=r.area, minlength=n + 1)[:n]
    seen = np.bincount(r.box, weights=r.visible_area, minlength=n + 1)[:n]
    np.testing.assert_allclose(seen / total, simvis.visibility(boxes, DEFAULT_SENSOR, occluders=walls), atol=1e-12)
    np.testing.assert_allclose(total, simvis.solid_angle(boxes, DEFAULT_SENSOR), rtol=1e-9)
    assert np.all(r.visible_area <= r.area + 1e-15)


def test_plot_scene_writes_a_png(tmp_path):
    boxes, classes = sample_highway_scene()
    path = tmp_path / "scene.png"
    assert plot_scene(boxes, DEFAULT_SENSOR, classes=classes, occluders=[[0, -12, 3, 30, 2, 6, 0]], path=path) is None
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000


def test_plot_scene_rejects_mismatched_classes():
    boxes, _ = sample_highway_scene()
    with pytest.raises(ValueError, match="classes"):
        plot_scene(boxes, DEFAULT_SENSOR, classes=[0, 1])


def test_importing_plot_does_not_import_matplotlib():
    """matplotlib is imported only when a figure is drawn (simvis[plot] is an optional extra)."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    code = "import sys, simvis, simvis.plot, simvis.scenes; print('matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env).stdout
    assert out.strip() == "False"
