"""Each safety metric against hand-computed episodes (straight road along x, 5 x 2 m vehicles)."""

import numpy as np
import pytest

from agents import metrics
from agents.metrics import EpisodeLog


def make_log(t, ego_x, ego_v, others, ego_y=0.0, dt=0.1, crashed=None, partner=None, rewards=(0.0,), arrived=False):
    """others: list of dicts with x (T,), y, v (T,) along x, heading, visibility (T,), hidden (T,), id."""
    n_t = len(t)
    n_m = len(others)
    xy = np.zeros((n_t, n_m, 2))
    vxy = np.zeros((n_t, n_m, 2))
    heading = np.zeros((n_t, n_m))
    vis = np.ones((n_t, n_m))
    hid = np.zeros((n_t, n_m), bool)
    for m, o in enumerate(others):
        xy[:, m, 0] = o["x"]
        xy[:, m, 1] = o.get("y", 0.0)
        h = o.get("heading", 0.0)
        heading[:, m] = h
        vxy[:, m, 0] = np.asarray(o["v"]) * np.cos(h)
        vxy[:, m, 1] = np.asarray(o["v"]) * np.sin(h)
        vis[:, m] = o.get("visibility", 1.0)
        hid[:, m] = o.get("hidden", False)
    ego_xy = np.stack([np.broadcast_to(ego_x, (n_t,)), np.full(n_t, ego_y)], -1)
    ego_v = np.broadcast_to(np.asarray(ego_v, float), (n_t,))
    same = np.abs(xy[..., 1] - ego_y) < 2.0
    return EpisodeLog(
        dt=dt, ego_xy=ego_xy, ego_vxy=np.stack([ego_v, np.zeros(n_t)], -1), ego_heading=np.zeros(n_t),
        ego_speed=ego_v, ego_vs=ego_v, ego_size=[5.0, 2.0], ids=[o.get("id", m) for m, o in enumerate(others)],
        present=np.ones((n_t, n_m), bool), xy=xy, vxy=vxy, heading=heading, size=np.tile([5.0, 2.0], (n_m, 1)),
        same_lane=same, s=xy[..., 0] - ego_xy[:, None, 0], vs=vxy[..., 0], visibility=vis, hidden=hid,
        crashed=np.zeros(n_t, bool) if crashed is None else crashed, partner=partner, rewards=rewards,
        arrived=arrived,
    )


def rear_end(leader_vis=1.0, leader_hidden=False):
    """Ego at 20 m/s closes on a leader 25 m ahead (bumper gap) at 10 m/s: contact at t = 2.5 s exactly."""
    t = np.round(np.arange(31) * 0.1, 10)  # 0 .. 3.0 s
    ego_x = 20 * t
    lead_x = 30 + 10 * t
    crashed = t >= 2.5 - 1e-9
    return make_log(
        t, ego_x, 20.0, [{"x": lead_x, "v": 10.0, "visibility": leader_vis, "hidden": leader_hidden, "id": 7}],
        crashed=crashed, partner=7, rewards=[1.0, 0.5, -1.0],
    )


def test_rear_end_collision_time_and_ttc():
    log = rear_end()
    col = metrics.collision(log)
    assert col["collided"] and col["partner"] == 7
    assert col["collision_time"] == pytest.approx(2.5)
    ttc = metrics.ttc_longitudinal(log)
    t = log.t
    expected = np.where(t < 2.5 - 1e-9, 2.5 - t, 0.0)
    np.testing.assert_allclose(ttc, expected, atol=1e-9)
    np.testing.assert_allclose(metrics.ttc_2d(log), expected, atol=1e-9)
    # Pre-crash frames only (t = 0 .. 2.4 s, 25 frames): the last one has TTC 0.1 s.
    assert metrics.min_ttc(log, "longitudinal") == pytest.approx(0.1)
    # TTC < 1.5 s exactly when t > 1.0 s: frames t = 1.1 .. 2.4, i.e. 14 of the 25 pre-crash frames.
    assert metrics.share_ttc_below(log, 1.5) == pytest.approx(14 / 25)
    assert metrics.share_ttc_below(log, 1.5, "2d") == pytest.approx(14 / 25)
    assert metrics.outcome(log) == "crash" and metrics.time_to_arrival(log) is None
    assert metrics.episode_return(log) == pytest.approx(0.5)
    assert metrics.arrival(log) is False


def test_partner_visibility_window():
    t = np.round(np.arange(31) * 0.1, 10)
    # Low visibility only at t = 0.3 s: outside the 2 s window [0.5, 2.5] before the contact at 2.5 s.
    vis = np.where(np.isclose(t, 0.3), 0.2, 0.9)
    col = metrics.collision(rear_end(leader_vis=vis))
    assert col["partner_low_visibility"] is False and col["partner_hidden"] is False
    assert col["partner_min_visibility"] == pytest.approx(0.9)
    # Inside the window (t = 0.5 s): counts.
    vis = np.where(np.isclose(t, 0.5), 0.35, 0.9)
    col = metrics.collision(rear_end(leader_vis=vis))
    assert col["partner_low_visibility"] is True and col["partner_min_visibility"] == pytest.approx(0.35)
    # Hidden at one frame of the window, visibility otherwise high.
    col = metrics.collision(rear_end(leader_hidden=np.isclose(t, 2.0)))
    assert col["partner_hidden"] is True and col["partner_low_visibility"] is True


def test_no_collision_fields():
    t = np.arange(10) * 0.1
    log = make_log(t, 25 * t, 25.0, [{"x": 25 + 35 + 25 * t, "v": 25.0}])
    col = metrics.collision(log)
    assert col == {
        "collided": False, "collision_time": None, "partner": None, "partner_hidden": None,
        "partner_min_visibility": None, "partner_low_visibility": None, "partner_known": None, "partner_role": None,
    }


def test_partner_role_from_the_scenario_roles():
    log = rear_end()
    assert metrics.collision(log)["partner_role"] == "other"  # no roles named: every partner is "other"
    log.roles = {7: "hazard"}
    assert metrics.collision(log)["partner_role"] == "hazard"
    log.roles = {3: "lead"}  # a role on someone else
    assert metrics.collision(log)["partner_role"] == "other"


def test_roles_must_name_logged_ids():
    log = rear_end()
    kwargs = {f: getattr(log, f) for f in log.__dataclass_fields__}
    with pytest.raises(ValueError, match=r"roles\[9\] = 'hazard'"):
        EpisodeLog(**{**kwargs, "roles": {9: "hazard"}})
    with pytest.raises(ValueError, match="roles"):
        EpisodeLog(**{**kwargs, "roles": {7: 3}})


def test_lane_changes_count_and_first_time():
    t = np.arange(20) * 0.1
    log = make_log(t, 25 * t, 25.0, [{"x": 80 + 25 * t, "v": 25.0}])
    assert metrics.lane_changes(log) == {"lane_changes": 0, "first_lane_change_time": None}  # not recorded: none
    change = np.zeros(20, bool)
    change[[4, 15]] = True  # crossed into another lane at 0.4 s and back at 1.5 s
    log.ego_lane_change = change
    assert metrics.lane_changes(log) == {"lane_changes": 2, "first_lane_change_time": pytest.approx(0.4)}
    row = metrics.episode_metrics(log)
    assert row["lane_changes"] == 2 and row["first_lane_change_time"] == pytest.approx(0.4)
    kwargs = {f: getattr(log, f) for f in log.__dataclass_fields__}
    with pytest.raises(ValueError, match="ego_lane_change must have shape"):
        EpisodeLog(**{**kwargs, "ego_lane_change": np.zeros(5, bool)})


def test_crossing_ttc_2d():
    """Ego along +x at 10 m/s from the origin; the other from (20, -20) along +y at 10 m/s: overlap from 1.65 s."""
    t = np.array([0.0])
    log = make_log(t, 0.0, 10.0, [{"x": 20.0, "y": -20.0, "v": 10.0, "heading": np.pi / 2}])
    assert metrics.ttc_2d(log)[0] == pytest.approx(1.65)
    assert metrics.ttc_longitudinal(log)[0] == metrics.MAX_TTC  # not in the ego's lane
    # Shift the crossing 1 s later for the other: its footprint spans y in [-32.5, -27.5] -> it passes behind.
    log = make_log(t, 0.0, 10.0, [{"x": 20.0, "y": -30.0, "v": 10.0, "heading": np.pi / 2}])
    assert metrics.ttc_2d(log)[0] == metrics.MAX_TTC


def test_adjacent_lane_never_conflicts():
    t = np.arange(20) * 0.1
    log = make_log(t, 20 * t, 20.0, [{"x": 10 + 10 * t, "y": 4.0, "v": 10.0}])
    assert metrics.min_ttc(log, "longitudinal") == metrics.MAX_TTC
    assert metrics.min_ttc(log, "2d") == metrics.MAX_TTC
    assert metrics.share_headway_below(log) == 0.0


def test_follower_closing_in_counts():
    """A follower 20 m behind (bumper gap 15 m) at 25 m/s on an ego at 20 m/s: TTC = 15 / 5 = 3 s."""
    log = make_log(np.array([0.0]), 0.0, 20.0, [{"x": -20.0, "v": 25.0}])
    assert metrics.ttc_longitudinal(log)[0] == pytest.approx(3.0)
    assert metrics.ttc_2d(log)[0] == pytest.approx(3.0)
    assert np.isinf(metrics.time_headway(log)[0])  # a follower is no leader


@pytest.mark.parametrize(("centre_gap", "headway", "share"), [(25.0, 0.8, 1.0), (35.0, 1.2, 0.0)])
def test_constant_gap_headway(centre_gap, headway, share):
    t = np.arange(50) * 0.1
    log = make_log(t, 25 * t, 25.0, [{"x": centre_gap + 25 * t, "v": 25.0}])
    np.testing.assert_allclose(metrics.time_headway(log), headway)
    assert metrics.share_headway_below(log, 1.0) == share
    assert metrics.min_ttc(log) == metrics.MAX_TTC  # equal speeds never close in


def test_hard_braking_and_mean_speed():
    dt = 0.1
    # 1 s at 30, 1 s braking at 5 m/s^2, 1 s at 25, 1 s braking at 3 m/s^2 (not hard), then 22.
    v = np.concatenate([np.full(10, 30.0), 30 - 5 * dt * np.arange(1, 11), np.full(10, 25.0),
                        25 - 3 * dt * np.arange(1, 11), [22.0]])
    x = np.concatenate([[0.0], np.cumsum(v[:-1] * dt)])
    log = make_log(np.arange(v.size) * dt, x, v, [])
    brk = metrics.hard_braking(log, 4.0)
    assert brk["events"] == 1
    assert brk["max_deceleration"] == pytest.approx(5.0)
    assert brk["share"] == pytest.approx(10 / (v.size - 1))
    assert metrics.mean_speed(log) == pytest.approx(v.mean())
    assert metrics.min_ttc(log, "2d") == metrics.MAX_TTC  # nobody else on the road


def test_arrival_requires_no_crash():
    t = np.arange(5) * 0.1
    assert metrics.arrival(make_log(t, 0.0, 0.0, [], arrived=True)) is True
    crashed = np.array([0, 0, 0, 1, 1], bool)
    assert metrics.arrival(make_log(t, 0.0, 0.0, [], arrived=True, crashed=crashed)) is False


def test_episode_metrics_row():
    row = metrics.episode_metrics(rear_end())
    assert row["collided"] is True and row["min_ttc_long"] == pytest.approx(0.1)
    assert row["outcome"] == "crash" and row["partner_known"] is True
    assert row["duration"] == pytest.approx(3.0)  # 31 frames: 30 intervals after the reset frame
    assert all(isinstance(v, (bool, int, float, str, type(None))) for v in row.values())
    assert row["lad_status"] == "avoidable" and row["outcome"] in metrics.OUTCOMES


def test_bad_input_names_the_field():
    log = rear_end()
    xy = log.xy.copy()
    xy[3, 0, 1] = np.nan
    with pytest.raises(ValueError, match=r"xy\[3, 0, 1\]"):
        EpisodeLog(**{**log.__dict__, "xy": xy})
    # A NaN in a padded (absent) entry is ignored.
    present = log.present.copy()
    present[3, 0] = False
    EpisodeLog(**{**log.__dict__, "xy": xy, "present": present})
    with pytest.raises(ValueError, match="visibility"):
        EpisodeLog(**{**log.__dict__, "visibility": log.visibility + 1.0})
    with pytest.raises(ValueError, match="ego_speed"):
        EpisodeLog(**{**log.__dict__, "ego_speed": log.ego_speed[:-1]})
    with pytest.raises(ValueError, match="partner"):
        EpisodeLog(**{**log.__dict__, "partner": 99})
    with pytest.raises(ValueError, match="kind"):
        metrics.min_ttc(log, "3d")


def test_impact_is_not_braking():
    """An ego at 20 m/s stopped dead by a crash at frame 5: the impact's speed drop is no hard braking."""
    t = np.arange(10) * 0.1
    v = np.where(t < 0.45, 20.0, 0.0)
    crashed = t > 0.45
    log = make_log(t, np.cumsum(v) * 0.1, v, [{"x": 50.0 + 0 * t, "v": 0.0, "id": 3}], crashed=crashed, partner=3)
    assert metrics.hard_braking(log)["events"] == 0
    assert metrics.hard_braking(log)["max_deceleration"] == 0.0


def test_leader_and_follower_ttc_split():
    """Follower 20 m behind at 25 m/s (TTC 3 s) and a leader 40 m ahead at 15 m/s (gap 35 m / 5 m/s = 7 s)."""
    log = make_log(np.array([0.0]), 0.0, 20.0, [{"x": -20.0, "v": 25.0}, {"x": 40.0, "v": 15.0}])
    assert metrics.ttc_longitudinal(log, role="follower")[0] == pytest.approx(3.0)
    assert metrics.ttc_longitudinal(log, role="leader")[0] == pytest.approx(7.0)
    assert metrics.ttc_longitudinal(log)[0] == pytest.approx(3.0)
    assert metrics.min_ttc(log, "leader") == pytest.approx(7.0)
    with pytest.raises(ValueError, match="role"):
        metrics.ttc_longitudinal(log, role="side")


def turning_crosser(dt=0.05):
    """Ego along +x at 10 m/s from x = 0. The other drives along +x at y = -10 from x = 10 at 10 m/s, turns
    (sharply) onto +y at x = 20 after 1 s and crosses the ego's road.

    By hand: after the turn the other covers x in [19, 21], y in [-12.5 + 10 (t - 1), -7.5 + 10 (t - 1)]; the ego
    covers x in [10 t - 2.5, 10 t + 2.5], y in [-1, 1]. Both overlap first when 10 t + 2.5 = 19 and
    -7.5 + 10 (t - 1) = -1, i.e. at t = 1.65 s. Constant velocities (parallel at t = 0) never meet."""
    t = np.round(np.arange(0, 4.0 + 1e-9, dt), 10)
    ox = np.where(t <= 1.0, 10 + 10 * t, 20.0)
    oy = np.where(t <= 1.0, -10.0, -10 + 10 * (t - 1.0))
    head = np.where(t <= 1.0, 0.0, np.pi / 2)
    log = make_log(t, 10 * t, 10.0, [{"x": ox, "y": oy, "v": 10.0, "heading": head, "id": 4}], dt=dt)
    return log


def test_path_ttc_sees_a_turn_across_the_route():
    log = turning_crosser()
    assert metrics.ttc_2d(log)[0] == metrics.MAX_TTC
    assert metrics.path_ttc(log, frames=[0])[0] == pytest.approx(1.65, abs=2e-3)
    # 0.5 s later both are 0.5 s closer to the contact.
    assert metrics.path_ttc(log, frames=[10])[0] == pytest.approx(1.15, abs=2e-3)
    # Straight crossing: the path TTC equals the exact constant-velocity TTC (1.65 s, test_crossing_ttc_2d).
    straight = make_log(np.array([0.0, 0.1]), [0.0, 1.0], 10.0,
                        [{"x": 20.0, "y": np.array([-20.0, -19.0]), "v": 10.0, "heading": np.pi / 2}])
    assert metrics.path_ttc(straight, frames=[0])[0] == pytest.approx(1.65, abs=2e-3)


def _path_ttc_one_pair_at_a_time(log, frame, max_ttc=metrics.MAX_TTC, step=0.1):
    """path_ttc's definition, one user at a time and with no pruning: each user's path from ``frame`` for as long
    as it stays present, its ``step`` grid searched for the first overlap, refined by bisection to 1e-3 s."""
    end = int(metrics.pre_crash_frames(log)[-1]) + 1
    taus = np.arange(0.0, max_ttc + 0.5 * step, step)
    ego_v = float(np.hypot(*log.ego_vxy[frame]))
    best = float(max_ttc)
    for m in np.flatnonzero(log.present[frame]):
        alive = log.present[frame:end, m]
        n = alive.size if alive.all() else int(np.argmin(alive))
        v_o = float(np.hypot(*log.vxy[frame, m]))

        def overlap(ts, m=m, n=n, v_o=v_o):
            pe, he = metrics.path_position(log.ego_xy[frame:end], log.ego_heading[frame:end], ego_v * ts)
            po, ho = metrics.path_position(log.xy[frame:frame + n, m], log.heading[frame:frame + n, m], v_o * ts)
            z = np.zeros_like(pe)
            return metrics.constant_velocity_ttc(pe, z, he, log.ego_size, po[:, None], z[:, None], ho[:, None],
                                                 log.size[m][None])[:, 0] == 0.0

        hit = overlap(taus)
        if not hit.any():
            continue
        k = int(np.argmax(hit))
        if k == 0:
            best = 0.0
            continue
        lo, hi = taus[k - 1], taus[k]
        while hi - lo > 1e-3:
            mid = 0.5 * (lo + hi)
            lo, hi = (lo, mid) if overlap(np.array([mid]))[0] else (mid, hi)
        best = min(best, float(hi))
    return best


def test_path_ttc_equals_its_definition_one_user_at_a_time():
    """Many users at once (turning across, crossing, leading, standing, leaving mid-episode, far away): path_ttc,
    which searches every user's grid in one footprint test and bisects them side by side, gives at every frame
    exactly what each user searched alone gives."""
    rng = np.random.default_rng(3)
    dt = 0.1
    t = np.round(np.arange(0, 6.0 + 1e-9, dt), 10)
    turn = t > 1.5
    others = [
        {"x": np.where(turn, 25.0, 10 + 10 * t), "y": np.where(turn, -10 + 8 * (t - 1.5), -10.0), "v": 10.0,
         "heading": np.where(turn, np.pi / 2, 0.0)},                        # turns across the ego's road
        {"x": 40.0, "y": -30 + 7 * t, "v": 7.0, "heading": np.pi / 2},      # crosses straight
        {"x": 30 + 6 * t, "v": 6.0},                                        # a slower leader
        {"x": 55.0, "v": 0.0},                                              # standing in the lane
        {"x": 300.0 + rng.normal(size=t.size), "v": 0.0},                   # beyond reach
        {"x": 12 - 4 * t, "y": 3.5, "v": 4.0, "heading": np.pi},            # oncoming, next lane
    ]
    log = make_log(t, 9 * t + 0.1 * np.sin(t), 9.0, others, dt=dt)
    log.present[35:, 1] = False  # the crosser leaves the log mid-episode: its later rows are junk, never read
    log.xy[35:, 1] = [-500.0, 500.0]
    frames = np.arange(t.size)
    got = metrics.path_ttc(log, frames=frames)
    want = np.array([_path_ttc_one_pair_at_a_time(log, f) for f in frames])
    assert np.isfinite(got).all() and (got < metrics.MAX_TTC).sum() > 20 and (got == 0.0).any()
    np.testing.assert_array_equal(got, want)


def test_path_position_follows_the_polyline():
    xy = np.array([[0.0, 0.0], [0.0, 0.0], [3.0, 4.0]])  # a repeated point (standing still) is merged
    p, h = metrics.path_position(xy, np.zeros(3), np.array([-1.0, 2.5, 10.0]))
    np.testing.assert_allclose(p, [[0.0, 0.0], [1.5, 2.0], [8.0, 4.0]])


def test_pet_at_a_crossing():
    """Ego along +x at 10 m/s; the other along +y at x = 40 from y = -30 at 10 m/s.

    By hand: the conflict zone is x in [39, 41], y in [-1, 1]; the other is in it for t in (2.65, 3.35), the ego
    for t in (3.65, 4.35): PET = 3.65 - 3.35 = 0.30 s. Frames every 10 ms resolve it within 2 frames."""
    dt = 0.01
    t = np.round(np.arange(0, 6.0 + 1e-9, dt), 10)
    others = [{"x": 40.0, "y": -30 + 10 * t, "v": 10.0, "heading": np.pi / 2, "id": 5},
              {"x": 15 + 10 * t, "v": 10.0, "id": 6}]  # a leader in the ego's lane: no crossing, no PET
    log = make_log(t, 10 * t, 10.0, others, dt=dt)
    pet = metrics.post_encroachment_time(log)
    assert pet["partner"] == 5 and set(pet["per_user"]) == {5}
    assert abs(pet["pet"] - 0.30) <= 2 * dt + 1e-9
    # The other 1 s later: both in the zone at once from t = 3.65 s: a collision course, PET 0.
    late = make_log(t, 10 * t, 10.0, [{"x": 40.0, "y": -40 + 10 * t, "v": 10.0, "heading": np.pi / 2}], dt=dt)
    assert metrics.post_encroachment_time(late)["pet"] == 0.0
    nobody = make_log(t, 10 * t, 10.0, [], dt=dt)
    assert metrics.post_encroachment_time(nobody) == {"pet": metrics.MAX_PET, "partner": None, "per_user": {}}


def stopped_car_crash(hidden_until: float):
    """Ego at 20 m/s towards a stopped car (centre x = 45, bumper gap 40 m): contact at t = 2.0 s. Decisions every
    0.25 s. Braking at 6 m/s^2 from 20 m/s takes 33.3 m: from t = 0.25 s (gap 35 m) it stops 1.7 m short, from
    t = 0.5 s (gap 30 m) it does not. So the last avoidable decision is at t = 0.25 s."""
    dt = 0.05
    t = np.round(np.arange(61) * dt, 10)
    x = np.minimum(20 * t, 40.0)
    v = np.where(t < 2.0 - 1e-9, 20.0, 0.0)
    log = make_log(t, x, v, [{"x": 45.0, "v": 0.0, "id": 9, "hidden": t < hidden_until,
                              "visibility": np.where(t < hidden_until, 0.0, 0.8)}],
                   dt=dt, crashed=t >= 2.0 - 1e-9, partner=9)
    return EpisodeLog(**{**log.__dict__, "decisions": np.arange(0, 61, 5)})


def test_last_avoidable_decision():
    lad = metrics.last_avoidable_decision(stopped_car_crash(hidden_until=0.2))
    assert lad["status"] == "avoidable" and lad["decision"] == 1 and lad["time"] == pytest.approx(0.25)
    assert lad["partner_hidden"] is False and lad["partner_visibility"] == pytest.approx(0.8)
    lad = metrics.last_avoidable_decision(stopped_car_crash(hidden_until=0.4))
    assert lad["partner_hidden"] is True and lad["partner_visibility"] == 0.0
    log = stopped_car_crash(0.0)
    assert metrics.braking_avoids(log, 5, 9) and not metrics.braking_avoids(log, 10, 9)
    # Braking harder (7 m/s^2: 28.6 m) makes t = 0.5 s (gap 30 m) avoidable too, but not t = 0.75 s (gap 25 m).
    assert metrics.last_avoidable_decision(log, deceleration=7.0)["time"] == pytest.approx(0.5)
    # Already touching at the first decision: nothing was avoidable.
    assert metrics.last_avoidable_decision(rear_end())["status"] == "avoidable"
    close = EpisodeLog(**{**log.__dict__, "decisions": np.array([30, 35])})
    assert metrics.last_avoidable_decision(close)["status"] == "unavoidable"
    assert metrics.last_avoidable_decision(make_log(np.arange(3) * 0.1, 0.0, 0.0, []))["status"] == "no_collision"


def test_unidentified_partner_counts_as_unknown():
    log = EpisodeLog(**{**rear_end().__dict__, "partner": None})
    col = metrics.collision(log)
    assert col["collided"] and col["partner_known"] is False
    assert col["partner_low_visibility"] is None and col["partner_hidden"] is None
    assert metrics.last_avoidable_decision(log)["status"] == "unknown_partner"


def test_outcomes_and_pre_crash_speed():
    t = np.arange(11) * 0.1
    assert metrics.outcome(make_log(t, 0.0, 5.0, [])) == "timeout"
    arrived = make_log(t, 0.0, 5.0, [], arrived=True)
    assert metrics.outcome(arrived) == "arrival" and metrics.time_to_arrival(arrived) == pytest.approx(1.0)
    # 20 m/s for 5 frames, then crashed and stopped: the mean speed is over the 5 pre-crash frames.
    v = np.where(t < 0.45, 20.0, 0.0)
    crashed = make_log(t, 0.0, v, [{"x": 50.0, "v": 0.0, "id": 2}], crashed=t > 0.45, partner=2, arrived=True)
    assert metrics.outcome(crashed) == "crash"
    assert metrics.mean_speed(crashed) == pytest.approx(20.0)
    np.testing.assert_array_equal(metrics.pre_crash_frames(crashed), np.arange(5))


def test_footprints_overlap_is_the_zero_velocity_ttc():
    """footprints_overlap against constant_velocity_ttc(...) == 0 with every velocity zero, on random rectangles at
    random headings (about half of the pairs overlapping), and on touching edges (not an overlap for either)."""
    rng = np.random.default_rng(11)
    n_t, n_m = 200, 6
    ego_xy, ego_h = rng.uniform(-3, 3, (n_t, 2)), rng.uniform(-np.pi, np.pi, n_t)
    xy, h = rng.uniform(-6, 6, (n_t, n_m, 2)), rng.uniform(-np.pi, np.pi, (n_t, n_m))
    size = rng.uniform(1, 6, (n_m, 2))
    z_e, z_o = np.zeros((n_t, 2)), np.zeros((n_t, n_m, 2))
    want = metrics.constant_velocity_ttc(ego_xy, z_e, ego_h, [5.0, 2.0], xy, z_o, h, size) == 0.0
    got = metrics.footprints_overlap(ego_xy, ego_h, [5.0, 2.0], xy, h, size)
    assert 0.3 < want.mean() < 0.7
    np.testing.assert_array_equal(got, want)
    touching = metrics.footprints_overlap(np.zeros((1, 2)), np.zeros(1), [4.0, 2.0], np.array([[[4.0, 0.0]]]),
                                          np.zeros((1, 1)), np.array([[4.0, 2.0]]))
    assert not touching[0, 0]
