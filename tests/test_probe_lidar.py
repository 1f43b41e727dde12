"""The lidar road map (envs.lidar_road_visibility): probes seen by the lidar's rays, on hand-built scenes, and
against the exact probe visibility as an independent reference."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401  (registers the ids)
import simvis
from envs.lidar_road_visibility import lidar_probe_visibility, ray_range_grid
from simvis.lidar import HDL64E, VLP16, scan

SENSOR = np.array([0.0, 0.0, 1.8])
MOTO = (2.2, 0.8, 1.5)


def probe(x, y, size=MOTO):
    return [x, y, size[2] / 2, *size, 0.0]


def grid(boxes=(), occluders=(), pattern=HDL64E):
    b = np.asarray(boxes, dtype=float).reshape(-1, 7)
    occ = np.asarray(occluders, dtype=float).reshape(-1, 7)
    return ray_range_grid(scan(b, SENSOR, occluders=occ, pattern=pattern, noise_std=0.0, drop_prob=0.0), pattern)


def test_a_wall_in_front_hides_a_probe_and_open_space_is_visible():
    wall = [12.0, 0.0, 1.5, 0.4, 6.0, 3.0, 0.0]  # 3 m high, 6 m wide, 12 m ahead
    g = grid(occluders=[wall])
    vis, rays = lidar_probe_visibility(np.array([probe(25.0, 0.0), probe(25.0, 20.0), probe(-25.0, 0.0)]), SENSOR, g,
                                       HDL64E)
    assert rays.min() > 20  # every probe is crossed by rays
    assert vis.tolist() == [0.0, 1.0, 1.0]  # behind the wall: every ray returns at the wall; beside/behind: open


def test_a_return_inside_the_probe_counts_as_reaching_it():
    # a real motorcycle exactly where the probe stands: its returns lie at the probe's entry, so it is seen
    vis, _ = lidar_probe_visibility(np.array([probe(25.0, 0.0)]), SENSOR, grid(boxes=[probe(25.0, 0.0)]), HDL64E)
    assert vis[0] == 1.0
    # and one a metre nearer on the same line stops the rays before the probe: hidden behind it
    vis, _ = lidar_probe_visibility(np.array([probe(25.0, 0.0)]), SENSOR, grid(boxes=[probe(22.0, 0.0)]), HDL64E)
    assert vis[0] < 0.2


def test_no_ray_reaches_a_probe_beyond_range_or_below_the_beams():
    g = grid(pattern=VLP16)
    far = probe(130.0, 0.0)  # beyond the VLP-16's 100 m
    low = [3.0, 0.0, 0.1, 0.6, 0.6, 0.2, 0.0]  # a flat box 3 m ahead: below the -15 deg beam
    vis, rays = lidar_probe_visibility(np.array([far, low, probe(20.0, 0.0)]), SENSOR, g, VLP16)
    assert rays[:2].tolist() == [0, 0] and vis[:2].tolist() == [0.0, 0.0]  # hidden: no ray reaches them
    assert rays[2] > 0 and vis[2] == 1.0


def test_share_of_rays_matches_the_exact_probe_visibility_behind_a_low_barrier():
    # the independent reference: simvis.probe_visibility's exact solid-angle share, sampled by ~0.2 x 0.4 deg rays
    barrier = [[10.0, 0.0, 0.5, 0.5, 8.0, 1.0, 0.0]]
    probes = np.array([probe(20.0, 0.0, (4.5, 1.9, 1.5)), probe(16.0, 1.0, (4.5, 1.9, 1.5))])
    exact = simvis.probe_visibility(probes, SENSOR, occluders=barrier)
    vis, rays = lidar_probe_visibility(probes, SENSOR, grid(occluders=barrier), HDL64E)
    assert ((exact > 0.2) & (exact < 0.9)).all()  # partly hidden
    assert rays.min() > 100
    np.testing.assert_allclose(vis, exact, atol=0.08)  # the rays' angular grid, not the exact boundary


@pytest.mark.slow
def test_env_lidar_source_has_the_box_maps_probes():
    env = gym.make("simvis/intersection-fast-v0", config={"perception": "detector", "shadow": "lidar"})
    env.reset(seed=0)
    u = env.unwrapped
    from envs.road_visibility import env_road_visibility

    lidar, boxes = u.road_visibility(), env_road_visibility(u, "3d")
    assert lidar.lane_indices == boxes.lane_indices and len(lidar.lanes) > 0
    for a, b in zip(lidar.lanes, boxes.lanes):
        np.testing.assert_array_equal(a.s, b.s)
        np.testing.assert_array_equal(a.occupied, b.occupied)
        assert ((a.visibility >= 0) & (a.visibility <= 1)).all()
    assert u.road_visibility() is lidar  # once per step
    env.close()


def test_lidar_scorer_on_an_env_state_keeps_the_box_maps_probes():
    # the fast twin of the test above: the lidar scorer of a state plugged into road_visibility (no detector)
    from envs.lidar_road_visibility import lidar_scorer
    from envs.road_visibility import env_road_visibility, probe_reference, road_visibility
    from envs.scene import sensor_origin

    env = gym.make("simvis/intersection-fast-v0")
    env.reset(seed=0)
    u = env.unwrapped
    st = u.simvis_state()
    boxes = env_road_visibility(u)
    cls, size = probe_reference(u.config)
    lidar = road_visibility(u, perceived_boxes=st.perceived_boxes[st.listed], static_occluders=st.scene.occluders,
                            origin=sensor_origin(u), perception_range=u.config["perception_range"],
                            spacing=boxes.spacing, probe_size=size, probe_class=cls, threshold=boxes.threshold,
                            shadow="lidar", scorer=lidar_scorer(st.scene, sensor_origin(u), HDL64E))
    assert lidar.lane_indices == boxes.lane_indices
    vis_l = np.concatenate([lv.visibility for lv in lidar.lanes])
    vis_b = np.concatenate([lv.visibility for lv in boxes.lanes])
    assert len(vis_l) == len(vis_b) > 100
    # the buildings hide the crossing lanes from both maps: they agree on most probes
    hid_l = np.concatenate([lv.hidden for lv in lidar.lanes])
    hid_b = np.concatenate([lv.hidden for lv in boxes.lanes])
    assert hid_b.any() and (hid_l == hid_b).mean() > 0.7
    env.close()


def test_lidar_source_needs_the_detector():
    with pytest.raises(ValueError, match="'shadow': 'lidar' needs perception 'detector'"):
        gym.make("simvis/intersection-fast-v0", config={"shadow": "lidar"})
    with pytest.raises(ValueError, match="'3d', '2d' or 'lidar'"):
        gym.make("simvis/intersection-fast-v0", config={"shadow": "radar"})


def _vectorized_lidar_probe_visibility(probes, origin, ranges, pattern, tolerance):
    """The vectorized form the compiled ray count replaced (every candidate (probe, ray) pair as arrays, the slab
    test of ``simvis.raycast``): the reference its counts must equal."""
    from simvis.boxes import wrap_angle
    from simvis.raycast import slab_bounds, slab_interval

    p, o, k = probes, origin, len(probes)
    rel = p[:, :3] - o
    dist, half = np.hypot(rel[:, 0], rel[:, 1]), 0.5 * np.hypot(p[:, 3], p[:, 4])
    az_c = np.arctan2(rel[:, 1], rel[:, 0])
    az_half = np.where(dist > half, np.arcsin(np.minimum(half / np.maximum(dist, 1e-12), 1.0)), np.pi)
    r_lo, r_hi = np.maximum(dist - half, 1e-9), dist + half
    z_lo, z_hi = rel[:, 2] - 0.5 * p[:, 5], rel[:, 2] + 0.5 * p[:, 5]
    el = np.arctan2(np.stack([z_lo, z_lo, z_hi, z_hi]), np.stack([r_lo, r_hi, r_lo, r_hi]))
    el_lo, el_hi = el.min(axis=0), el.max(axis=0)
    step = 2.0 * np.pi / pattern.azimuth_steps
    c_lo = np.floor(wrap_angle(az_c - az_half - float(pattern.azimuths[0])) / step).astype(np.int64)
    n_cols = np.minimum(np.ceil(2.0 * az_half / step).astype(np.int64) + 2, pattern.azimuth_steps)
    elev, pi, ri, ci = pattern.elevations, [], [], []
    for i in range(k):
        ring = np.flatnonzero((elev >= el_lo[i]) & (elev <= el_hi[i]))
        col = (c_lo[i] + np.arange(n_cols[i])) % pattern.azimuth_steps
        pi.append(np.full(len(ring) * len(col), i))
        ri.append(np.repeat(ring, len(col)))
        ci.append(np.tile(col, len(ring)))
    pi, ri, ci = np.concatenate(pi), np.concatenate(ri), np.concatenate(ci)
    e, a = elev[ri], pattern.azimuths[ci]
    d = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], axis=1)
    lo, hi = slab_bounds(o, p)
    cos_h, sin_h = np.cos(p[pi, 6]), np.sin(p[pi, 6])
    dl = np.stack([cos_h * d[:, 0] + sin_h * d[:, 1], -sin_h * d[:, 0] + cos_h * d[:, 1], d[:, 2]], axis=1)
    t_lo, t_hi = slab_interval(lo[pi], hi[pi], dl)
    t_in, t_out = t_lo.max(axis=1), t_hi.min(axis=1)
    through = (t_in <= t_out) & (t_out >= 0) & (t_in <= pattern.max_range)
    reached = ranges[ri, ci] >= np.maximum(t_in, 0.0) - tolerance
    count = np.bincount(pi[through], minlength=k)
    clear = np.bincount(pi[through & reached], minlength=k)
    return np.where(count > 0, clear / np.maximum(count, 1), 0.0), count


def test_compiled_ray_count_equals_the_vectorized_slab_test_on_recorded_env_states():
    # the junction's probes and scans at recorded steps (buildings, crossing traffic, probes inside vehicles),
    # with both patterns: the compiled count must give the same counts and shares, bit for bit
    from envs.lidar_road_visibility import RANGE_TOLERANCE
    from envs.road_visibility import env_road_visibility, probe_reference, road_visibility
    from envs.scene import sensor_origin
    from simvis.boxes import contains_origin

    env = gym.make("simvis/intersection-fast-v0")
    env.reset(seed=3)
    u = env.unwrapped
    cls, size = probe_reference(u.config)
    checked = 0
    for step in range(3):
        st, o = u.simvis_state(), np.asarray(sensor_origin(u), dtype=float)
        boxes_map, recorded = env_road_visibility(u), []
        road_visibility(u, perceived_boxes=st.perceived_boxes[st.listed], static_occluders=st.scene.occluders,
                        origin=o, perception_range=u.config["perception_range"], spacing=boxes_map.spacing,
                        probe_size=size, probe_class=cls, threshold=boxes_map.threshold, shadow="lidar",
                        scorer=lambda p, rec=recorded: rec.append(np.array(p)) or np.ones(len(p)))
        probes = np.concatenate(recorded)
        b, occ = st.scene.boxes, st.scene.occluders
        b, occ = b[~contains_origin(b, o)], occ[~contains_origin(occ, o)]
        for pattern in (HDL64E, VLP16) if step == 0 else (HDL64E,):
            sc = scan(b, o, occluders=occ, pattern=pattern, noise_std=0.0, drop_prob=0.0)
            g = ray_range_grid(sc, pattern, o)  # the compiled ranges: LidarScan.ranges, bit for bit
            np.testing.assert_array_equal(g, ray_range_grid(sc, pattern))
            assert np.isfinite(g).sum() == len(sc) > 1000
            vis, rays = lidar_probe_visibility(probes, o, g, pattern)
            ref_vis, ref_rays = _vectorized_lidar_probe_visibility(probes, o, g, pattern, RANGE_TOLERANCE)
            np.testing.assert_array_equal(rays, ref_rays)
            np.testing.assert_array_equal(vis, ref_vis)
            assert (rays > 0).sum() > 100 and 0 < (vis < 1).sum() < len(vis)  # reached, and hidden, probes
            checked += 1
        env.step(1)
    assert checked == 4
    env.close()
