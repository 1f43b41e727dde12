"""Named calibrations (``perception_config["calibration"] = "mixed-v3"``): an alternative that leaves the default alone.

The study's committed ``calibrated`` arms ran on the default table, so the default must stay that file, bit for
bit, and every default observation must be the one the default file gives; the alternative must load, be the
table it claims to be (the 3000-step mixed pillar model on the mixed test frames), and change what it should.
"""

from __future__ import annotations

import hashlib

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401
from envs.calibrated import (
    DEFAULTS,
    NAMED_CALIBRATIONS,
    SHIPPED_CALIBRATION,
    TABLES,
    calibration_file,
    load_calibration,
)

#: sha256 of the committed default, simvis/data/perception_calibration.json (written at 7413698 from 1225 highway
#: frames of the shipped detector). Switching the default is a commit of its own, with its parts re-run (issue 31).
DEFAULT_SHA256 = "1d4773d00749039ec3485febe6246e2faf2302b5f37ca38123d4c8890a69d944"


def sha256(path) -> str:
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


def observe(calibration, steps=3, seed=3):
    """Observations and reported visibilities of the intersection under ``calibrated`` for a few steps."""
    pc = {} if calibration == "unset" else {"calibration": calibration}
    env = gym.make("simvis/intersection-fast-v0", config={"perception": "calibrated", "perception_config": pc})
    obs, info = env.reset(seed=seed)
    out = [np.asarray(obs, dtype=np.float64).copy()]
    for _ in range(steps):
        obs, *_ = env.step(1)
        out.append(np.asarray(obs, dtype=np.float64).copy())
    env.close()
    return np.stack(out)


def test_the_default_is_still_the_shipped_file_unchanged():
    assert DEFAULTS["calibration"] is None
    assert calibration_file(None) == SHIPPED_CALIBRATION
    assert sha256(SHIPPED_CALIBRATION) == DEFAULT_SHA256
    default, explicit = load_calibration(), load_calibration(str(SHIPPED_CALIBRATION))
    for key in TABLES:
        np.testing.assert_array_equal(getattr(default, key), getattr(explicit, key))


def test_default_observations_are_the_default_files_and_the_alternative_changes_them():
    unset, by_path = observe("unset"), observe(str(SHIPPED_CALIBRATION))
    np.testing.assert_array_equal(unset, by_path)
    mixed = observe("mixed-v3")
    assert mixed.shape == unset.shape
    assert not np.array_equal(mixed, unset)  # other noise scales and misses
    np.testing.assert_array_equal(mixed[:, 0], unset[:, 0])  # the ego row is never perceived through the table


def test_mixed_v3_is_the_3000_step_mixed_model_on_the_mixed_test_frames():
    import json

    path = calibration_file("mixed-v3")
    assert path == NAMED_CALIBRATIONS["mixed-v3"] and path.is_file() and path != SHIPPED_CALIBRATION
    src = json.loads(path.read_text())["source"]
    assert src["detector"] == "models/detector_mixed_3k_w0.pt"
    assert src["data"] == "data/mixed/test" and src["frames"] == 1026
    assert "simvis/left-turn-v0" in src["envs"] and "simvis/occluded-merge-v0" in src["envs"]
    mixed, default = load_calibration("mixed-v3"), load_calibration()
    # the same bins (the perception and the calibrated planner read both the same way), other values
    np.testing.assert_array_equal(mixed.visibility_edges, default.visibility_edges)
    np.testing.assert_array_equal(mixed.range_edges_m, default.range_edges_m)
    for key in TABLES:
        assert getattr(mixed, key).shape == getattr(default, key).shape
        assert not np.array_equal(getattr(mixed, key), getattr(default, key)), key


def test_the_calibrated_planner_and_the_study_digest_follow_the_name():
    from agents.calibrated_planner import make_calibrated_planner
    from agents.study.parts import behaviour

    env = gym.make("simvis/intersection-fast-v0",
                   config={"perception": "calibrated", "perception_config": {"calibration": "mixed-v3"}})
    planner = make_calibrated_planner(env)
    np.testing.assert_array_equal(planner.calibration.recall, load_calibration("mixed-v3").recall)
    env.close()
    default = behaviour("simvis/intersection-v0", "calibrated", {})
    named = behaviour("simvis/intersection-v0", "calibrated", {"perception_config": {"calibration": "mixed-v3"}})
    assert default["calibration_sha256"] == DEFAULT_SHA256  # the committed arms' digests do not move
    assert named["calibration_sha256"] == sha256(calibration_file("mixed-v3"))


@pytest.mark.parametrize("bad", ["mixed-v4", "Mixed-V3", "default"])
def test_an_unknown_name_is_refused_in_one_line_listing_the_valid_ones(bad):
    with pytest.raises(ValueError) as exc:
        gym.make("simvis/highway-fast-v0",
                 config={"perception": "calibrated", "perception_config": {"calibration": bad}})
    msg = str(exc.value)
    assert "\n" not in msg and repr(bad) in msg and "'mixed-v3'" in msg and "None" in msg


def test_a_missing_file_is_still_named_as_a_file(tmp_path):
    missing = tmp_path / "nope.json"
    with pytest.raises(ValueError, match=r"calibration file .*nope\.json' does not exist.*'mixed-v3'"):
        load_calibration(missing)
