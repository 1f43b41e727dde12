"""``simvis.visibility_many`` equals a loop over ``simvis.visibility``."""

from __future__ import annotations

import numpy as np
import pytest
from test_visibility import random_3d_scene

import simvis
from simvis.scenes import DEFAULT_SENSOR, random_highway_scene


def _frames(rng, k):
    scenes, origins = [], []
    for i in range(k):
        if i % 3 == 2:
            scenes.append(random_3d_scene(rng, 6))  # crashes, the seam, a box overhead
            origins.append(np.zeros(3))
        else:
            # the same scene seen from a sensor shifted along the road (frames of one episode)
            scenes.append(random_highway_scene(rng, int(rng.integers(0, 40))) + [i * 3.0, 0, 0, 0, 0, 0, 0])
            origins.append(np.array([i * 3.0, 0.0, DEFAULT_SENSOR[2]]))
    return scenes, origins


@pytest.mark.parametrize("ordering", ["depth", "center"])
def test_visibility_many_equals_the_loop(ordering):
    rng = np.random.default_rng(0)
    scenes, origins = _frames(rng, 9)
    scenes[4] = np.zeros((0, 7))  # an empty frame
    walls = np.array([[20.0, 9.0, 4.0, 30.0, 1.0, 8.0, 0.0]])
    for occ in (None, walls, [walls if k % 2 else np.zeros((0, 7)) for k in range(len(scenes))]):
        per = occ if isinstance(occ, list) else [occ] * len(scenes)
        many = simvis.visibility_many(scenes, origins, occluders=occ, ordering=ordering)
        loop = [simvis.visibility(s, o, occluders=x, ordering=ordering) for s, o, x in zip(scenes, origins, per)]
        assert len(many) == len(loop)
        for k, (a, b) in enumerate(zip(many, loop)):
            assert a.shape == b.shape, k
            np.testing.assert_allclose(a, b, atol=1e-12, rtol=0, err_msg=f"frame {k}")


def test_visibility_many_other_methods_policies_and_shared_origin():
    rng = np.random.default_rng(1)
    scenes = [random_highway_scene(rng, 8) for _ in range(3)]
    ego = [0.0, 0.0, 0.75, 4.5, 1.9, 1.5, 0.0]
    scenes[1] = np.concatenate([scenes[1], [ego]])
    for policy in ("zero", "one", "drop"):
        many = simvis.visibility_many(scenes, DEFAULT_SENSOR, contains_sensor=policy)
        for s, v in zip(scenes, many):
            np.testing.assert_allclose(v, simvis.visibility(s, DEFAULT_SENSOR, contains_sensor=policy), atol=1e-12)
    many = simvis.visibility_many(scenes[:1], [DEFAULT_SENSOR], method="exact-shapely")
    np.testing.assert_allclose(many[0], simvis.visibility(scenes[0], DEFAULT_SENSOR), atol=1e-9)
    assert simvis.visibility_many([], DEFAULT_SENSOR) == []


def test_visibility_many_names_the_frame():
    ok = [[10.0, 0, 0.75, 4.5, 1.9, 1.5, 0]]
    with pytest.raises(ValueError, match=r"scenes\[1\]: boxes row 0: column 'y' is nan"):
        simvis.visibility_many([ok, [[10.0, np.nan, 0.75, 4.5, 1.9, 1.5, 0]]], (0, 0, 1.8))
    with pytest.raises(ValueError, match=r"scenes\[0\]: boxes row 0: the origin"):
        simvis.visibility_many([ok], (10, 0, 1.0))
    with pytest.raises(ValueError, match=r"origins\[1\]: origin"):
        simvis.visibility_many([ok, ok], [(0, 0, 1.8), (0, np.inf, 1.8)])
    with pytest.raises(ValueError, match="origins: 1 given for 2 scenes"):
        simvis.visibility_many([ok, ok], [(0, 0, 1.8)])
    with pytest.raises(ValueError, match="one \\(N, 7\\) array"):
        simvis.visibility_many(np.array(ok), (0, 0, 1.8))
