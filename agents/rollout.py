"""Run one episode with a policy and record it, frame by frame, as an :class:`agents.metrics.EpisodeLog`.

The recorder reads the *true* road (every vehicle and solid obstacle) at every simulation frame -- it hooks the
road's ``step`` of the episode's own road object, nothing global -- and the true visibility and the hidden flags
of every object from the simvis env at every policy step (``env.unwrapped.simvis_state()``). On a bare
highway-env env every object has visibility 1 and is never hidden.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from .metrics import EpisodeLog

Policy = Callable[[np.ndarray], int]


def _scene_objects(u) -> list:
    try:
        from envs import scene_objects
    except ImportError:  # pragma: no cover - envs is part of simvis
        return [v for v in u.road.vehicles if v is not u.vehicle]
    return scene_objects(u)


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


class _Recorder:
    """Collects frames of one episode; ``frame()`` is called after every simulation step."""

    def __init__(self, u) -> None:
        self.u = u
        self.ids: dict[int, int] = {}  # python id(obj) -> log id
        self.rows: list[dict] = []
        self.ego: list[tuple] = []
        self.crashed: list[bool] = []
        self.vis: dict[int, float] = {}
        self.hidden: dict[int, bool] = {}
        self.sizes: dict[int, tuple[float, float]] = {}
        self._next_bare_id = 1

    def object_id(self, o) -> int:
        key = id(o)
        if key not in self.ids:
            sid = getattr(o, "simvis_id", None)
            if sid is None:
                sid = 1_000_000 + self._next_bare_id
                self._next_bare_id += 1
            self.ids[key] = int(sid)
        return self.ids[key]

    def update_visibility(self) -> None:
        """Take the true visibility and the hidden flags of the current policy step."""
        u = self.u
        if not hasattr(u, "simvis_state"):
            return
        st = u.simvis_state()
        self.vis = {self.object_id(o): float(v) for o, v in zip(st.objects, st.visibility)}
        self.hidden = {self.object_id(o): not bool(li) for o, li in zip(st.objects, st.listed)}

    def frame(self) -> None:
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
        row = {}
        for o in _scene_objects(u):
            oid = self.object_id(o)
            pos = np.asarray(o.position, float)
            vel = np.asarray(getattr(o, "velocity", np.zeros(2)), float)
            s_o, r_o = lane.local_coordinates(pos)
            same = abs(r_o) < width / 2 and abs(_wrap(o.heading - lane.heading_at(s_o))) < np.pi / 4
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
    rec = _Recorder(u)
    rec.update_visibility()
    rec.frame()
    road = u.road
    original_step = road.step

    def hooked(dt: float) -> None:
        original_step(dt)
        rec.frame()

    road.step = hooked  # this episode's road object only
    rewards: list[float] = []
    partner = None
    arrived = False
    try:
        done = False
        while not done:
            action = policy(obs)
            obs, reward, terminated, truncated, info = env.step(action)
            rewards.append(float(reward))
            rec.update_visibility()
            ids = np.asarray(info.get("collision_ids", []), dtype=np.int64)
            if partner is None and ids.size:
                partner = int(ids[0])
            done = bool(terminated or truncated)
        arrived = _arrived(u)
    finally:
        road.step = original_step
    log = _build(rec, u, partner, rewards, arrived)
    log.meta = {**(meta or {}), "seed": int(seed), "steps": len(rewards), "wall_s": time.perf_counter() - t0}
    return log


def _arrived(u) -> bool:
    ego = u.vehicle
    if ego.crashed:
        return False
    if hasattr(u, "has_arrived"):
        return bool(u.has_arrived(ego))
    name = type(u).__name__.lower()
    if "merge" in name:
        return bool(ego.position[0] > 370)
    return False


def _build(rec: _Recorder, u, partner, rewards, arrived) -> EpisodeLog:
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
    has_vis = hasattr(u, "simvis_state")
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
            if has_vis:
                vis[t, j] = v.get(oid, 0.0)  # not yet in the scene at the last policy step: unseen
                hid[t, j] = h.get(oid, True)
            else:
                vis[t, j] = 1.0
                hid[t, j] = False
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
    )
