"""Run one episode with a policy and record it, frame by frame, as an :class:`agents.metrics.EpisodeLog`.

The recorder reads the *true* road (every vehicle and solid obstacle) at every simulation frame -- through the
env's frame callback (``env.unwrapped.add_frame_callback``) -- and the true visibility and the hidden flags of
every object from the simvis env at every policy step (``env.unwrapped.simvis_state()``). Objects are keyed on
their ``simvis_id`` (unique per episode): never on Python's ``id()``, which CPython reuses for a new vehicle once
a departed one is freed (the intersection removes and spawns vehicles mid-episode).

Only simvis envs can be recorded (``import envs``; ids ``simvis/...``): a bare highway-env env has no ids, no
visibility and no hidden flags.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from envs import scene_objects
from envs.vehicles import simvis_id as vehicle_id
from simvis.boxes import wrap_angle

from .metrics import EpisodeLog

Policy = Callable[[np.ndarray], int]


def simvis_id(o) -> int:
    """The episode-unique id of a road object; ``ValueError`` for an object a simvis env did not adopt."""
    sid = vehicle_id(o)
    if sid is None:
        raise ValueError(f"road object {type(o).__name__} at {getattr(o, 'position', '?')} has no simvis_id: "
                         "record_episode needs a simvis env (ids 'simvis/...', import envs)")
    return int(sid)


def collision_partner(info: dict) -> int | None:
    """The simvis id of the object the ego hit in this step (``info["collision_id"]``, -1: none), or None."""
    pid = int(info.get("collision_id", -1))
    return pid if pid >= 0 else None


class _Recorder:
    """Collects frames of one episode; ``frame()`` is called after every simulation step."""

    def __init__(self, u) -> None:
        self.u = u
        self.rows: list[tuple] = []
        self.ego: list[tuple] = []
        self.crashed: list[bool] = []
        self.vis: dict[int, float] = {}
        self.hidden: dict[int, bool] = {}
        self.sizes: dict[int, tuple[float, float]] = {}
        self.decisions: list[int] = []
        self.lane_change: list[bool] = []
        self.lane_index = None

    def decision(self) -> None:
        """A policy decision is taken on the current (last recorded) frame: store what perception reported."""
        st = self.u.simvis_state()
        self.vis = {simvis_id(o): float(v) for o, v in zip(st.objects, st.visibility)}
        self.hidden = {simvis_id(o): not bool(li) for o, li in zip(st.objects, st.listed)}
        row, _, _ = self.rows[-1]
        self.rows[-1] = (row, dict(self.vis), dict(self.hidden))
        self.decisions.append(len(self.rows) - 1)

    def frame(self, u=None) -> None:
        u = self.u
        ego = u.vehicle
        lane = ego.lane
        s_e, _ = lane.local_coordinates(ego.position)
        h_lane = lane.heading_at(s_e)
        d = np.array([np.cos(h_lane), np.sin(h_lane)])
        width = float(lane.width_at(s_e))
        ego_v = np.asarray(ego.velocity, float)
        self.ego.append((*ego.position, *ego_v, ego.heading, ego.speed, float(ego_v @ d)))
        self.crashed.append(bool(ego.crashed))
        li = ego.lane_index  # (from node, to node, lane id): a new lane id on the same segment is a lane change
        prev, self.lane_index = self.lane_index, li
        self.lane_change.append(prev is not None and prev[:2] == li[:2] and prev[2] != li[2])
        row = {}
        for o in scene_objects(u):
            oid = simvis_id(o)
            pos = np.asarray(o.position, float)
            vel = np.asarray(getattr(o, "velocity", np.zeros(2)), float)
            s_o, r_o = lane.local_coordinates(pos)
            same = abs(r_o) < width / 2 and abs(wrap_angle(o.heading - lane.heading_at(s_o))) < np.pi / 4
            row[oid] = (pos[0], pos[1], vel[0], vel[1], float(o.heading), bool(same), float(s_o - s_e),
                        float(vel @ d))
            self.sizes.setdefault(oid, (float(o.LENGTH), float(o.WIDTH)))
        self.rows.append((row, dict(self.vis), dict(self.hidden)))


def record_episode(env, policy: Policy, seed: int, meta: dict | None = None, reset_policy: bool = True) -> EpisodeLog:
    """Reset ``env`` with ``seed``, drive it with ``policy(obs) -> action`` to the end, return the log.

    ``policy`` may have a ``reset()`` method (called after the env's reset when ``reset_policy``). The returned
    log's ``meta`` holds ``meta`` plus ``seed``, ``steps`` (policy steps) and ``wall_s`` (seconds spent).
    """
    t0 = time.perf_counter()
    obs, info = env.reset(seed=int(seed))
    if reset_policy and hasattr(policy, "reset"):
        policy.reset()
    u = env.unwrapped
    if not hasattr(u, "simvis_state"):
        raise ValueError(f"record_episode needs a simvis env (ids 'simvis/...'), got {type(u).__name__}")
    rec = _Recorder(u)
    rec.frame()
    remove = u.add_frame_callback(rec.frame)
    rewards: list[float] = []
    partner = None
    try:
        done = False
        while not done:
            rec.decision()
            action = policy(obs)
            obs, reward, terminated, truncated, info = env.step(action)
            rewards.append(float(reward))
            hit = collision_partner(info)
            if partner is None and hit is not None:
                partner = hit
            done = bool(terminated or truncated)
        arrived = bool(info["arrived"])  # the env's own goal test (envs.episode), False without a goal
    finally:
        remove()
    log = _build(rec, u, partner, rewards, arrived, scenario_roles(info))
    log.meta = {**(meta or {}), "seed": int(seed), "steps": len(rewards), "wall_s": time.perf_counter() - t0}
    return log


def scenario_roles(info: dict) -> dict[int, str]:
    """Id -> role of the road users a scenario names in ``info["scenario"]`` (its ``<role>_id`` entries; -1: none).

    >>> scenario_roles({"scenario": {"speed": 25.0, "lead_id": 1.0, "hazard_id": 2.0}})
    {1: 'lead', 2: 'hazard'}
    >>> scenario_roles({"scenario": {"hazard_id": -1.0}}), scenario_roles({})
    ({}, {})
    """
    return {int(v): k[: -len("_id")] for k, v in info.get("scenario", {}).items() if k.endswith("_id") and v >= 0}


def _build(rec: _Recorder, u, partner, rewards, arrived, roles: dict[int, str]) -> EpisodeLog:
    n_t = len(rec.rows)
    all_ids = sorted({oid for row, _, _ in rec.rows for oid in row})
    col = {oid: j for j, oid in enumerate(all_ids)}
    n_m = len(all_ids)
    present = np.zeros((n_t, n_m), bool)
    xy = np.zeros((n_t, n_m, 2))
    vxy = np.zeros((n_t, n_m, 2))
    heading = np.zeros((n_t, n_m))
    same = np.zeros((n_t, n_m), bool)
    s = np.zeros((n_t, n_m))
    vs = np.zeros((n_t, n_m))
    vis = np.zeros((n_t, n_m))
    hid = np.ones((n_t, n_m), bool)
    for t, (row, v, h) in enumerate(rec.rows):
        for oid, (x, y, vx, vy, hd, sl, ds, vv) in row.items():
            j = col[oid]
            present[t, j] = True
            xy[t, j] = (x, y)
            vxy[t, j] = (vx, vy)
            heading[t, j] = hd
            same[t, j] = sl
            s[t, j] = ds
            vs[t, j] = vv
            vis[t, j] = v.get(oid, 0.0)  # not yet in the scene at the last policy step: unseen
            hid[t, j] = h.get(oid, True)
    ego = np.array(rec.ego, dtype=float).reshape(n_t, 7)
    size = np.array([rec.sizes[oid] for oid in all_ids], dtype=float).reshape(n_m, 2)
    if partner is not None and partner not in col:
        partner = None
    dt = 1.0 / float(u.config["simulation_frequency"])
    return EpisodeLog(
        dt=dt, ego_xy=ego[:, :2], ego_vxy=ego[:, 2:4], ego_heading=ego[:, 4], ego_speed=ego[:, 5],
        ego_vs=ego[:, 6], ego_size=[u.vehicle.LENGTH, u.vehicle.WIDTH],
        ids=np.array(all_ids, dtype=np.int64), present=present, xy=xy, vxy=vxy, heading=heading, size=size,
        same_lane=same, s=s, vs=vs, visibility=np.clip(vis, 0.0, 1.0), hidden=hid,
        crashed=np.array(rec.crashed, bool), partner=partner, rewards=np.array(rewards, float), arrived=arrived,
        decisions=np.array(rec.decisions, dtype=np.int64),
        roles={oid: role for oid, role in roles.items() if oid in col},
        ego_lane_change=np.array(rec.lane_change, bool),
    )
