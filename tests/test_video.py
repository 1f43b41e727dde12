"""The recorded videos are readable: the legend sits below the scene (never over the ego), every frame has a
caption, and the last frame of an episode that ended early says why in red."""

from __future__ import annotations

import numpy as np
import pytest

from envs.render import LEGEND
from envs.video import CAPTION_PX, compose_frame, record

EGO_GREEN = np.array(LEGEND[0][1])  # highway-env's ego colour, the legend's first entry


def _scene_part(frame: np.ndarray, scene_h: int) -> np.ndarray:
    return frame[CAPTION_PX:CAPTION_PX + scene_h]


def _ego_pixels(img: np.ndarray) -> int:
    return int((np.abs(img.astype(int) - EGO_GREEN).sum(-1) < 40).sum())


def _red_caption(frame: np.ndarray) -> bool:
    bar = frame[:CAPTION_PX].astype(int)
    return bool(((bar[..., 0] > 150) & (bar[..., 1] < 60) & (bar[..., 2] < 60)).any())


def test_compose_frame_keeps_the_scene_whole_and_puts_the_legend_below():
    scene = np.random.default_rng(0).integers(0, 255, (150, 600, 3), dtype=np.uint8)
    frame = compose_frame(scene, "simvis/cutout-v0  seed 0  step 3 of 40")
    assert frame.dtype == np.uint8 and frame.shape[1] == 600 and frame.shape[0] > 150 + CAPTION_PX
    np.testing.assert_array_equal(_scene_part(frame, 150), scene)  # nothing drawn over the scene
    legend = frame[CAPTION_PX + 150:]
    assert _ego_pixels(legend) > 0  # the legend, with its ego swatch, is in the strip below
    assert not _red_caption(frame)
    assert _red_caption(compose_frame(scene, "END: the ego crashed at step 3", alert=True))


def test_compose_frame_fits_a_narrow_scene():
    frame = compose_frame(np.zeros((100, 120, 3), np.uint8), "a caption far longer than the frame is wide " * 3)
    assert frame.shape[1] == 120  # the legend wraps into one column, the caption is shortened


def test_the_ego_is_visible_in_every_frame_and_the_end_is_explained():
    frames, ended = record("simvis/highway-fast-v0", 0, 12, "random", {"vehicles_density": 3.0, "vehicles_count": 12})
    assert ended is not None and ended.startswith("the ego crashed at step 3")
    assert len(frames) == 4
    for frame in frames[:-1]:  # highway-fast's view is 600 x 150; the crashed ego is drawn red
        assert _ego_pixels(_scene_part(frame, 150)) > 20, "the ego is hidden"
    assert [_red_caption(f) for f in frames] == [False, False, False, True]


def test_a_recording_that_runs_to_its_steps_is_not_marked_as_ended():
    frames, ended = record("simvis/highway-fast-v0", 0, 2, "idle", {"vehicles_count": 6})
    assert ended is None and len(frames) == 3 and not any(_red_caption(f) for f in frames)
    with pytest.raises(ValueError, match="steps: expected at least 1"):
        record("simvis/highway-fast-v0", 0, 0, "idle", {})


@pytest.mark.slow
def test_the_intersection_video_stops_at_the_arrival_and_says_so():
    """The intersection video of seed 0 (IDLE) ends at step 9 of 40: the ego has arrived (issue 29)."""
    frames, ended = record("simvis/intersection-v0", 0, 40, "idle", {})
    assert ended == "the ego arrived at step 9" and len(frames) == 10
    assert _red_caption(frames[-1]) and not _red_caption(frames[-2])
    for frame in frames:
        assert _ego_pixels(_scene_part(frame, 600)) > 20  # 600 x 600 view; the ego arrives uncrashed
