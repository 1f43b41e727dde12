"""CalibratedVisibilityPlanner: IDM+MOBIL exactly without an informative column, margins from the calibration,
phantoms, determinism."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from scenes import episode_actions

import envs  # noqa: F401
from agents.calibrated_planner import (
    CalibratedParams,
    CalibratedVisibilityPlanner,
    PhantomTracker,
    closing_velocity,
    make_calibrated_planner,
)
from agents.observation import Perceived
from agents.rule_based import IDMMobilPlanner, idm_acceleration
from envs.calibrated import SHIPPED_CALIBRATION

ENV = "simvis/intersection-fast-v0"


def _rows(xy, vxy, vis, heading=None, length=5.0, width=2.0) -> Perceived:
    xy = np.asarray(xy, float).reshape(-1, 2)
    n = len(xy)
    h = np.zeros(n) if heading is None else np.asarray(heading, float)
    return Perceived(xy, np.asarray(vxy, float).reshape(-1, 2), h, np.full(n, length), np.full(n, width),
                     np.asarray(vis, float).reshape(-1), True)


@pytest.fixture(scope="module")
def env():
    e = gym.make(ENV, config={"perception": "calibrated"})
    yield e
    e.close()


@pytest.mark.parametrize("feature", ["constant", "off"])
def test_degrades_to_idm_mobil_exactly_without_information(feature):
    cfg = {"perception": "calibrated", "visibility_feature": feature}
    e1, e2 = gym.make(ENV, config=cfg), gym.make(ENV, config=cfg)
    cal = make_calibrated_planner(e2, margin_k=4.0, phantom_s=3.0)
    assert not cal.informative
    for seed in (0, 3):
        assert episode_actions(e1, IDMMobilPlanner(e1), seed) == episode_actions(e2, cal, seed), (feature, seed)
    assert cal.last_belief is None  # never built a belief


def test_informative_column_changes_decisions():
    """The control above would pass for a planner that is always IDM+MOBIL: with the column it must not be."""
    cfg = {"perception": "calibrated"}
    e1, e2 = gym.make(ENV, config=cfg), gym.make(ENV, config=cfg)
    cal = make_calibrated_planner(e2)
    assert cal.informative
    idm = IDMMobilPlanner(e1)
    differ = next((s for s in range(8) if episode_actions(e1, idm, s) != episode_actions(e2, cal, s)), None)
    assert differ is not None, "the calibrated planner took IDM+MOBIL's actions on every seed 0..7"


def test_zero_margins_and_no_phantoms_is_idm_mobil(env):
    """k = 0 and phantom_s = 0 leave the belief equal to the observation: same actions as IDM+MOBIL."""
    e1 = gym.make(ENV, config={"perception": "calibrated"})
    cal = make_calibrated_planner(env, margin_k=0.0, phantom_s=0.0)
    for seed in (2, 3):
        assert episode_actions(e1, IDMMobilPlanner(e1), seed) == episode_actions(env, cal, seed)


def test_margins_behind_low_visibility_leader_from_the_calibration(env):
    """Hand-worked from the calibration file: a leader 30 m ahead at reported visibility 0.1 vs 1.0."""
    planner = make_calibrated_planner(env, margin_k=2.0, accel_sigma=2.0, track_memory_s=1.0, speed_noise_gain=1.0)
    raw = json.loads(SHIPPED_CALIBRATION.read_text())
    sig = np.asarray(raw["position_sigma_m"])
    rec = np.asarray(raw["recall"])
    # bins: visibility 0.1 -> 0, 1.0 -> 4 (top); range 30 m -> bin 1 ([20, 40))
    tau_low = min((1 - rec[0, 1]) / rec[0, 1], 1.0)  # dt = 1 s
    tau_ref = min((1 - rec[4, 1]) / rec[4, 1], 1.0)
    pos_low = np.hypot(sig[0, 1], 0.5 * 2.0 * tau_low**2)
    pos_ref = np.hypot(sig[4, 1], 0.5 * 2.0 * tau_ref**2)
    spd_low = np.hypot(sig[0, 1], 2.0 * tau_low)
    spd_ref = np.hypot(sig[4, 1], 2.0 * tau_ref)
    want_lon = 2.0 * (pos_low - pos_ref)
    want_speed = 2.0 * (spd_low - spd_ref)

    beliefs = {}
    for vis in (1.0, 0.1):
        planner.reset()
        beliefs[vis] = planner.belief(_rows([[30.0, 0.0]], [[10.0, 0.0]], [vis]), 0.0, 1.0, np.zeros(2), 0.0)
    full, low = beliefs[1.0], beliefs[0.1]
    # a fully visible row is the observation itself
    assert full.length[0] == 5.0 and full.width[0] == 2.0 and full.time_gap_extra[0] == 0.0
    np.testing.assert_allclose(full.vxy[0], [10.0, 0.0])
    # the low-visibility one: nearer (longer footprint), slower (a leader), longer time gap
    np.testing.assert_allclose(low.margin_lon[0], want_lon, rtol=1e-12)
    np.testing.assert_allclose(low.length[0], 5.0 + 2 * want_lon, rtol=1e-12)
    np.testing.assert_allclose(low.width[0], 2.0 + 2 * 2.0 * (sig[0, 1] - sig[4, 1]), rtol=1e-12)
    np.testing.assert_allclose(low.vxy[0], [10.0 - want_speed, 0.0], rtol=1e-12)
    np.testing.assert_allclose(low.time_gap_extra[0], 2.0 * (tau_low - tau_ref), rtol=1e-12)
    # and IDM brakes harder behind it, at the same centre distance
    p = planner.p
    acc = {}
    for vis, b in beliefs.items():
        gap = 30.0 - 0.5 * (5.0 + b.length[0])
        g, vl, tg, s0 = planner.leader_terms(b, 0, gap)
        assert tg == pytest.approx(p.time_gap + b.time_gap_extra[0])
        acc[vis] = idm_acceleration(12.0, 15.0, g, vl, p, tg, s0)
    assert acc[0.1] < acc[1.0] - 0.1


def test_margins_grow_as_visibility_falls(env):
    planner = make_calibrated_planner(env)
    vis = np.array([1.0, 0.7, 0.5, 0.3, 0.1, 0.0])
    per = _rows(np.column_stack([np.full(6, 30.0), 4.0 * np.arange(6)]), np.tile([10.0, 0.0], (6, 1)), vis)
    b = planner.belief(per, 0.0, 1.0, np.zeros(2), 0.0)
    assert b.margin_lon[0] == 0.0
    assert np.all(b.margin_lon[-1] >= b.margin_lon[:-1])
    assert b.margin_lon[4] > b.margin_lon[1] and b.time_gap_extra[5] > b.time_gap_extra[0]


def test_crossing_vehicle_taken_faster_leader_slower():
    v = closing_velocity(np.array([[30.0, 0.0], [20.0, 25.0], [-15.0, 0.0]]),
                         np.array([[10.0, 0.0], [0.0, -8.0], [12.0, 0.0]]),
                         np.array([0.0, -np.pi / 2, 0.0]), np.full(3, 3.0), np.zeros(2), 0.0)
    np.testing.assert_allclose(v, [[7.0, 0.0], [0.0, -11.0], [15.0, 0.0]], atol=1e-12)


def test_phantom_persists_then_expires():
    tr = PhantomTracker(CalibratedParams(phantom_s=2.0, phantom_visibility=0.4))
    empty = _rows(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0))
    # a partly visible car (0.3) and a well visible one (0.9), 1 s apart, moving at 10 m/s in x
    assert tr.update(_rows([[30.0, 0.0], [20.0, 8.0]], [[10.0, 0.0], [10.0, 0.0]], [0.3, 0.9]), 0.0) == []
    assert tr.update(_rows([[40.0, 0.0], [30.0, 8.0]], [[10.0, 0.0], [10.0, 0.0]], [0.0, 0.9]), 1.0) == []
    # both vanish: only the one last seen at low visibility (a coasting track, 0) becomes a phantom
    for t in (2.0, 2.5, 3.0):
        ph = tr.update(empty, t)
        assert len(ph) == 1
        np.testing.assert_allclose(ph[0].xy, [40.0 + 10.0 * (t - 1.0), 0.0])
        assert ph[0].evidence == 0.0  # last seen with visibility > 0 at t = 0
    assert tr.update(empty, 3.2) == []  # 2.2 s after it left the observation: expired
    assert tr.tracks == []


def test_phantom_matched_when_the_row_returns():
    tr = PhantomTracker(CalibratedParams(phantom_s=3.0))
    empty = _rows(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0))
    tr.update(_rows([[30.0, 0.0]], [[10.0, 0.0]], [0.2]), 0.0)
    assert len(tr.update(empty, 1.0)) == 1
    # it comes back 1.5 m from the prediction (50, 0): the same object, no phantom left beside it
    assert tr.update(_rows([[51.5, 0.3]], [[10.0, 0.0]], [0.5]), 2.0) == []
    assert len(tr.tracks) == 1
    # a row far from every prediction is a new object; the old track, last seen at 0.5 >= 0.4, is no phantom
    assert tr.update(_rows([[0.0, 40.0]], [[0.0, 0.0]], [0.5]), 3.0) == []
    assert len(tr.tracks) == 1


def test_phantom_in_the_planners_belief_grows_then_expires(env):
    planner = make_calibrated_planner(env, phantom_s=2.0)
    empty = _rows(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0))
    planner.belief(_rows([[30.0, 0.0]], [[10.0, 0.0]], [0.1]), 0.0, 1.0, np.zeros(2), 0.0)
    m = []
    for t in (1.0, 2.0):
        b = planner.belief(empty, t, 1.0, np.zeros(2), 0.0)
        assert len(b) == 1 and bool(b.phantom[0]) and b.visibility[0] == 0.0
        m.append(b.margin_lon[0])
    assert m[1] > m[0] > 0
    assert len(planner.belief(empty, 3.0, 1.0, np.zeros(2), 0.0)) == 0
    # an earlier time is a new episode: the tracks start afresh
    planner.belief(_rows([[30.0, 0.0]], [[10.0, 0.0]], [0.1]), 5.0, 1.0, np.zeros(2), 0.0)
    assert len(planner.belief(empty, 0.0, 1.0, np.zeros(2), 0.0)) == 0


def test_same_time_update_is_idempotent():
    tr = PhantomTracker(CalibratedParams(phantom_s=2.0))
    empty = _rows(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0))
    tr.update(_rows([[30.0, 0.0]], [[10.0, 0.0]], [0.1]), 0.0)
    a = tr.update(empty, 1.0)
    b = tr.update(empty, 1.0)
    assert len(a) == len(b) == 1 and np.array_equal(a[0].xy, b[0].xy)


def test_deterministic_for_a_seed(env):
    planner = make_calibrated_planner(env)
    runs = [episode_actions(env, planner, 3) for _ in range(2)]
    assert runs[0] == runs[1] and len(runs[0]) > 1


def test_params_checked():
    with pytest.raises(ValueError, match="margin_k"):
        CalibratedParams(margin_k=-1.0)
    with pytest.raises(ValueError, match="match_gate_m"):
        CalibratedParams(match_gate_m=0.0)
    with pytest.raises(ValueError, match="cautious_only"):
        CalibratedParams(cautious_only=0.5)
    assert CalibratedParams(cautious_only=1.0).cautious_only is True  # the study's float arm parameters
    e = gym.make(ENV, config={"perception": "calibrated"})
    with pytest.raises(ValueError, match="margn_k"):
        make_calibrated_planner(e, margn_k=1.0)
    assert isinstance(make_calibrated_planner(e), CalibratedVisibilityPlanner)


def test_reads_track_memory_from_the_env():
    e = gym.make(ENV, config={"perception": "calibrated", "perception_config": {"track_memory_s": 0.5}})
    assert make_calibrated_planner(e).track_memory_s == 0.5
    assert make_calibrated_planner(e, track_memory_s=2.0).track_memory_s == 2.0


def test_tuning_summary_pairs_on_seeds():
    from agents.planner_tuning import summarize, tuning_seeds

    def row(point, seed, outcome, tta=""):
        return {"scenario": "s", "perception": "calibrated", "point": point, "margin_k": "", "phantom_s": "",
                "seed": seed, "outcome": outcome, "collided": int(outcome == "crash"), "duration_s": 10.0,
                "time_to_arrival_s": tta, "mean_speed": 5.0, "cpu_s": 0.1}

    rows = [row("idm-mobil", 0, "crash"), row("idm-mobil", 1, "arrival", 12.0), row("idm-mobil", 2, "crash"),
            row("k=2|phantom=2", 0, "arrival", 14.0), row("k=2|phantom=2", 1, "crash"),
            row("k=2|phantom=2", 2, "timeout")]
    by = {s["point"]: s for s in summarize(rows)}
    assert by["idm-mobil"]["crashes"] == 2 and by["idm-mobil"]["median_tta_s"] == 12.0
    pt = by["k=2|phantom=2"]
    assert (pt["crashes"], pt["arrivals"], pt["timeouts"]) == (1, 1, 1)
    assert (pt["only_idm_crashed"], pt["only_point_crashed"]) == (2, 1)
    assert pt["mcnemar_p"] == 1.0 and by["idm-mobil"]["mcnemar_p"] == 1.0  # 2 vs 1 discordant: p = 1
    assert tuning_seeds(2, 5) == [5, 6]
    with pytest.raises(ValueError, match="training range"):
        tuning_seeds(10, 995)


def test_cautious_only_is_never_bolder_than_idm_mobil(env):
    from agents.calibrated_planner import BOLDNESS

    cal = make_calibrated_planner(env, margin_k=4.0, phantom_s=2.0, cautious_only=True)
    idm = IDMMobilPlanner(env)
    names = {v: k for k, v in env.unwrapped.action_type.actions_indexes.items()}
    changed = 0
    for seed in (2, 3):
        obs, _ = env.reset(seed=seed)
        cal.reset()
        for _ in range(30):
            a, ref = cal(obs), idm(obs)  # the same observation, the same env state
            assert BOLDNESS[names[a]] <= BOLDNESS[names[ref]], (seed, names[a], names[ref])
            changed += a != ref
            obs, _, term, trunc, _ = env.step(a)
            if term or trunc:
                break
    assert changed > 0  # it still uses the column (more cautious somewhere)


def test_tuning_summary_exact_mcnemar_hand_worked():
    from agents.planner_tuning import summarize

    def row(point, seed, crash):
        return {"scenario": "s", "perception": "calibrated", "point": point, "margin_k": "", "phantom_s": "",
                "seed": seed, "outcome": "crash" if crash else "timeout", "collided": int(crash),
                "duration_s": 10.0, "time_to_arrival_s": "", "mean_speed": 5.0, "cpu_s": 0.1}

    rows = [row("idm-mobil", s, True) for s in range(6)] + [row("k=1|phantom=2", s, False) for s in range(6)]
    pt = {s["point"]: s for s in summarize(rows)}["k=1|phantom=2"]
    assert (pt["only_idm_crashed"], pt["only_point_crashed"]) == (6, 0)
    assert pt["mcnemar_p"] == round(2 * 0.5**6, 4)  # two-sided exact binomial, 6 of 6 discordant one way


def test_factory_takes_whole_params_and_the_rule_planners_keyword(env):
    from agents.rule_based import IDMParams

    pl = make_calibrated_planner(env, params=IDMParams(time_gap=2.0), calibrated=CalibratedParams(phantom_s=1.0),
                                 margin_k=3.0)
    assert pl.p.time_gap == 2.0 and pl.params.phantom_s == 1.0 and pl.params.margin_k == 3.0
    with pytest.raises(ValueError, match="once"):
        make_calibrated_planner(env, IDMParams(), params=IDMParams())


def test_registered_with_make_planner(env):
    from agents.rule_based import make_planner

    pl = make_planner("visibility-calibrated", env, margin_k=3.0)
    assert isinstance(pl, CalibratedVisibilityPlanner) and pl.params.margin_k == 3.0
