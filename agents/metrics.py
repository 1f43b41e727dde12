"""Safety metrics: plain functions over one episode log.

An :class:`EpisodeLog` holds what happened in one episode, frame by frame (a frame is one simulation step of
highway-env, ``dt`` seconds, 1/15 s on the default envs), in the *true* world: every vehicle on the road, not only
what the ego perceived. The functions below turn one log into numbers; :mod:`agents.stats` aggregates them over
episodes and compares arms.

Conventions (metres, seconds, m/s, world frame of highway-env, 2D):

* ``T`` frames, ``M`` other road users (vehicles and solid obstacles), padded: ``present[t, m]`` says whether user
  ``m`` exists at frame ``t``; padded entries are ignored, whatever their value.
* ``same_lane[t, m]``: user ``m`` is in the ego's lane (lateral offset within half a lane, heading within 45 deg of
  the lane) -- set by the recorder from the road geometry (:func:`agents.rollout.record_episode`).
* ``s[t, m]``: longitudinal offset of ``m``'s centre from the ego's centre along the ego's lane (+ ahead);
  ``vs[t, m]`` and ``ego_vs[t]``: speeds along the ego's lane direction.
* TTC values are capped at ``max_ttc`` (default 10 s): "no conflict within 10 s" is stored as 10, so that means,
  plots and JSON stay finite.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from simvis.boxes import bev_corners

MAX_TTC = 10.0
"""Cap on every time-to-collision value, s."""

LOW_VISIBILITY = 0.4
"""A collision partner with a true visibility below this share counts as poorly visible."""

PRE_COLLISION_WINDOW = 2.0
"""Seconds before a collision in which the partner's visibility is examined."""


@dataclass
class EpisodeLog:
    """One episode, frame by frame. Shapes: ``T`` frames, ``M`` other road users, ``P`` policy steps.

    Fields (units in brackets):
        dt: seconds between frames [s].
        ego_xy (T, 2) [m], ego_vxy (T, 2) [m/s], ego_heading (T,) [rad], ego_speed (T,) [m/s, signed].
        ego_vs (T,): ego speed along its own lane direction [m/s].
        ego_size (2,): length, width [m].
        ids (M,): integer id of each other road user (the env's vehicle id; obstacles get negative ids).
        present (T, M) bool; xy (T, M, 2); vxy (T, M, 2); heading (T, M); size (M, 2) length, width.
        same_lane (T, M) bool; s (T, M) [m]; vs (T, M) [m/s] -- see the module docstring.
        visibility (T, M): true visibility share in [0, 1] as the env computed it at the last policy step.
        hidden (T, M) bool: hidden from the ego's perception at the last policy step.
        crashed (T,) bool: the ego has crashed by this frame.
        partner: id of the road user the ego crashed into, or None.
        rewards (P,): reward of each policy step.
        arrived: the ego reached its goal (merge: passed the ramp; intersection: left on its exit lane).
        meta: free-form strings (env id, planner, seed, ...), copied into the episode table.
    """

    dt: float
    ego_xy: NDArray[np.float64]
    ego_vxy: NDArray[np.float64]
    ego_heading: NDArray[np.float64]
    ego_speed: NDArray[np.float64]
    ego_vs: NDArray[np.float64]
    ego_size: NDArray[np.float64]
    ids: NDArray[np.int64]
    present: NDArray[np.bool_]
    xy: NDArray[np.float64]
    vxy: NDArray[np.float64]
    heading: NDArray[np.float64]
    size: NDArray[np.float64]
    same_lane: NDArray[np.bool_]
    s: NDArray[np.float64]
    vs: NDArray[np.float64]
    visibility: NDArray[np.float64]
    hidden: NDArray[np.bool_]
    crashed: NDArray[np.bool_]
    partner: int | None
    rewards: NDArray[np.float64]
    arrived: bool = False
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"EpisodeLog.dt must be a positive number of seconds, got {self.dt!r}")
        self.ego_xy = _arr("ego_xy", self.ego_xy, float)
        n_t = self.ego_xy.shape[0] if self.ego_xy.ndim == 2 else -1
        if n_t < 1 or self.ego_xy.shape != (n_t, 2):
            raise ValueError(f"EpisodeLog.ego_xy must have shape (T, 2) with T >= 1, got {self.ego_xy.shape}")
        self.ids = _arr("ids", self.ids, np.int64)
        if self.ids.ndim != 1:
            raise ValueError(f"EpisodeLog.ids must have shape (M,), got {self.ids.shape}")
        n_m = self.ids.shape[0]
        shapes = {
            "ego_vxy": ((n_t, 2), float),
            "ego_heading": ((n_t,), float),
            "ego_speed": ((n_t,), float),
            "ego_vs": ((n_t,), float),
            "ego_size": ((2,), float),
            "present": ((n_t, n_m), bool),
            "xy": ((n_t, n_m, 2), float),
            "vxy": ((n_t, n_m, 2), float),
            "heading": ((n_t, n_m), float),
            "size": ((n_m, 2), float),
            "same_lane": ((n_t, n_m), bool),
            "s": ((n_t, n_m), float),
            "vs": ((n_t, n_m), float),
            "visibility": ((n_t, n_m), float),
            "hidden": ((n_t, n_m), bool),
            "crashed": ((n_t,), bool),
        }
        for name, (shape, dtype) in shapes.items():
            value = _arr(name, getattr(self, name), dtype)
            if value.shape != shape:
                raise ValueError(f"EpisodeLog.{name} must have shape {shape}, got {value.shape}")
            setattr(self, name, value)
        # Values that are used must be finite: check present entries of per-user fields, all ego fields.
        for name in ("ego_xy", "ego_vxy", "ego_heading", "ego_speed", "ego_vs", "ego_size"):
            _check_finite(name, getattr(self, name))
        for name in ("xy", "vxy", "heading", "s", "vs", "visibility"):
            value = getattr(self, name)
            mask = self.present if value.ndim == 2 else self.present[..., None] & np.ones(value.shape, bool)
            _check_finite(name, np.where(mask, value, 0.0))
        _check_finite("size", self.size)
        vis = np.where(self.present, self.visibility, 0.5)
        if np.any((vis < 0) | (vis > 1)):
            t, m = np.argwhere((vis < 0) | (vis > 1))[0]
            raise ValueError(f"EpisodeLog.visibility[{t}, {m}] = {self.visibility[t, m]} is outside [0, 1]")
        if self.partner is not None and int(self.partner) not in set(self.ids.tolist()):
            raise ValueError(f"EpisodeLog.partner = {self.partner} is not one of the logged ids")
        self.rewards = _arr("rewards", self.rewards, float).reshape(-1)
        _check_finite("rewards", self.rewards)

    @property
    def n_frames(self) -> int:
        return int(self.ego_xy.shape[0])

    @property
    def t(self) -> NDArray[np.float64]:
        """Time of each frame since the reset, shape (T,) [s]."""
        return np.arange(self.n_frames) * self.dt


def _arr(name: str, value, dtype) -> np.ndarray:
    try:
        return np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"EpisodeLog.{name} cannot be read as an array of {dtype}: {exc}") from None


def _check_finite(name: str, value: np.ndarray) -> None:
    bad = ~np.isfinite(value)
    if np.any(bad):
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"EpisodeLog.{name}{list(idx)} is {value[idx]!r}, not a finite number")


# --------------------------------------------------------------------------------------------- collisions


def collision_frame(log: EpisodeLog) -> int | None:
    """Index of the first frame at which the ego is crashed, or None."""
    hits = np.flatnonzero(log.crashed)
    return int(hits[0]) if hits.size else None


def collision(log: EpisodeLog, window: float = PRE_COLLISION_WINDOW, low: float = LOW_VISIBILITY) -> dict:
    """Whether the ego collided, when, with whom, and how visible the partner was before.

    The partner's visibility is examined over the frames with ``t_c - window <= t <= t_c`` (``t_c`` the collision
    time) at which it was on the road. Returns a dict:
    ``collided`` (bool), ``collision_time`` (s or None), ``partner`` (id or None),
    ``partner_hidden`` (hidden from perception at some frame of the window), ``partner_min_visibility``
    (minimum true visibility in the window), ``partner_low_visibility`` (that minimum below ``low``, or hidden).
    Without a collision the partner fields are None.
    """
    k = collision_frame(log)
    out = {
        "collided": k is not None,
        "collision_time": None if k is None else float(k * log.dt),
        "partner": None,
        "partner_hidden": None,
        "partner_min_visibility": None,
        "partner_low_visibility": None,
    }
    if k is None or log.partner is None:
        return out
    m = int(np.flatnonzero(log.ids == int(log.partner))[0])
    t = log.t
    frames = (t >= t[k] - window - 1e-9) & (t <= t[k] + 1e-9) & log.present[:, m]
    out["partner"] = int(log.partner)
    if not frames.any():
        # Never on the road in the window (cannot happen for a real collision): count it as unseen.
        out.update(partner_hidden=True, partner_min_visibility=0.0, partner_low_visibility=True)
        return out
    hidden = bool(log.hidden[frames, m].any())
    vmin = float(log.visibility[frames, m].min())
    out.update(partner_hidden=hidden, partner_min_visibility=vmin, partner_low_visibility=hidden or vmin < low)
    return out


# --------------------------------------------------------------------------------------------- time to collision


def ttc_longitudinal(log: EpisodeLog, max_ttc: float = MAX_TTC) -> NDArray[np.float64]:
    """Same-lane longitudinal time-to-collision at each frame, shape (T,) [s], capped at ``max_ttc``.

    For every same-lane user: bumper gap ``|s| - (L_ego + L_other) / 2`` divided by the closing speed (ego faster than
    a leader, or a follower faster than the ego); the minimum over users. An overlapping pair (gap <= 0) has TTC 0.
    """
    gap = np.abs(log.s) - 0.5 * (log.ego_size[0] + log.size[None, :, 0])
    ahead = log.s >= 0
    closing = np.where(ahead, log.ego_vs[:, None] - log.vs, log.vs - log.ego_vs[:, None])
    with np.errstate(divide="ignore", invalid="ignore"):
        ttc = np.where(closing > 0, gap / closing, np.inf)
    ttc = np.where(gap <= 0, 0.0, ttc)
    ttc = np.where(log.present & log.same_lane, ttc, np.inf)
    return np.minimum(ttc.min(axis=1, initial=np.inf), max_ttc)


def footprints(xy: np.ndarray, heading: np.ndarray, size: np.ndarray) -> np.ndarray:
    """Footprint corners (..., 4, 2) of rectangles, using the one box convention of simvis.boxes."""
    shape = heading.shape
    n = int(np.prod(shape)) if shape else 1
    boxes = np.zeros((n, 7))
    boxes[:, :2] = xy.reshape(n, 2)
    boxes[:, 2] = 0.5
    boxes[:, 3:5] = np.broadcast_to(size, shape + (2,)).reshape(n, 2)
    boxes[:, 5] = 1.0
    boxes[:, 6] = heading.reshape(n)
    return bev_corners(boxes).reshape(shape + (4, 2))


def constant_velocity_ttc(
    ego_xy: NDArray, ego_vxy: NDArray, ego_heading: NDArray, ego_size: NDArray,
    xy: NDArray, vxy: NDArray, heading: NDArray, size: NDArray,
) -> NDArray[np.float64]:
    """First time at which the ego's footprint and each other footprint overlap at constant velocities [s].

    Shapes: ego ``(T, 2)``, ``(T, 2)``, ``(T,)``, ``(2,)`` (length, width); others ``(T, M, 2)``, ``(T, M, 2)``,
    ``(T, M)``, ``(T, M, 2)`` or ``(M, 2)``. Returns ``(T, M)``: 0 for overlapping footprints, ``inf`` when they
    never meet. Exact for translating rectangles (separating-axis theorem on the four edge normals, each giving
    the time interval in which the projections overlap).
    """
    n_t, n_m = heading.shape
    ego_c = footprints(np.asarray(ego_xy, float), np.asarray(ego_heading, float), np.asarray(ego_size, float))
    size = np.broadcast_to(np.asarray(size, float), (n_t, n_m, 2))
    oth_c = footprints(np.asarray(xy, float), np.asarray(heading, float), size)  # (T, M, 4, 2)
    ego_axes = np.stack([np.cos(ego_heading), np.sin(ego_heading)], -1)
    ego_axes = np.stack([ego_axes, ego_axes[..., ::-1] * [-1, 1]], -2)  # (T, 2, 2)
    oth_axes = np.stack([np.cos(heading), np.sin(heading)], -1)
    oth_axes = np.stack([oth_axes, oth_axes[..., ::-1] * [-1, 1]], -2)  # (T, M, 2, 2)
    axes = np.concatenate([np.broadcast_to(ego_axes[:, None], (n_t, n_m, 2, 2)), oth_axes], axis=2)
    pe = np.einsum("tcd,tmad->tmac", ego_c, axes)  # (T, M, 4 axes, 4 corners)
    po = np.einsum("tmcd,tmad->tmac", oth_c, axes)
    e_lo, e_hi = pe.min(-1), pe.max(-1)
    o_lo, o_hi = po.min(-1), po.max(-1)
    w = np.einsum("tmd,tmad->tma", np.asarray(vxy, float) - np.asarray(ego_vxy, float)[:, None], axes)
    moving = np.abs(w) > 1e-12
    safe_w = np.where(moving, w, 1.0)
    t1 = (e_lo - o_hi) / safe_w
    t2 = (e_hi - o_lo) / safe_w
    static_overlap = (o_lo < e_hi) & (o_hi > e_lo)
    lo = np.where(moving, np.minimum(t1, t2), np.where(static_overlap, -np.inf, np.inf))
    hi = np.where(moving, np.maximum(t1, t2), np.where(static_overlap, np.inf, -np.inf))
    start = np.maximum(lo.max(-1), 0.0)
    end = hi.min(-1)
    return np.where(start <= end, start, np.inf)


def ttc_2d(log: EpisodeLog, max_ttc: float = MAX_TTC) -> NDArray[np.float64]:
    """2D constant-velocity time-to-collision at each frame, shape (T,) [s], capped at ``max_ttc``.

    Every user and the ego keep their current velocity vector and heading; the TTC is the first time their
    rectangular footprints overlap (:func:`constant_velocity_ttc`), 0 if they already overlap. Minimum over users.
    """
    n_t, n_m = log.present.shape
    if n_m == 0:
        return np.full(n_t, float(max_ttc))
    ttc = constant_velocity_ttc(
        log.ego_xy, log.ego_vxy, log.ego_heading, log.ego_size, log.xy, log.vxy, log.heading, log.size[None]
    )
    ttc = np.where(log.present, ttc, np.inf)
    return np.minimum(ttc.min(axis=1), max_ttc)


def min_ttc(log: EpisodeLog, kind: str = "longitudinal", max_ttc: float = MAX_TTC) -> float:
    """Minimum TTC over the episode [s], ``kind`` in {"longitudinal", "2d"}, capped at ``max_ttc``."""
    return float(_ttc(log, kind, max_ttc).min())


def share_ttc_below(log: EpisodeLog, threshold: float = 1.5, kind: str = "longitudinal") -> float:
    """Share of frames (= share of time) with TTC strictly below ``threshold`` seconds."""
    return float(np.mean(_ttc(log, kind, MAX_TTC) < threshold))


def _ttc(log: EpisodeLog, kind: str, max_ttc: float) -> NDArray[np.float64]:
    if kind == "longitudinal":
        return ttc_longitudinal(log, max_ttc)
    if kind == "2d":
        return ttc_2d(log, max_ttc)
    raise ValueError(f"TTC kind must be 'longitudinal' or '2d', got {kind!r}")


# --------------------------------------------------------------------------------------------- headway, braking


def time_headway(log: EpisodeLog) -> NDArray[np.float64]:
    """Time headway to the nearest same-lane leader at each frame, shape (T,) [s].

    Bumper gap divided by the ego's speed along its lane; ``inf`` without a leader or when the ego is (nearly)
    standing (speed <= 0.1 m/s), 0 when overlapping.
    """
    ahead = log.present & log.same_lane & (log.s >= 0)
    gap = log.s - 0.5 * (log.ego_size[0] + log.size[None, :, 0])
    gap = np.where(ahead, gap, np.inf).min(axis=1)
    v = log.ego_vs
    with np.errstate(divide="ignore", invalid="ignore"):
        hw = np.where(v > 0.1, np.maximum(gap, 0.0) / v, np.inf)
    return np.where(np.isfinite(gap), hw, np.inf)


def share_headway_below(log: EpisodeLog, threshold: float = 1.0) -> float:
    """Share of time with a time headway strictly below ``threshold`` seconds."""
    return float(np.mean(time_headway(log) < threshold))


def ego_acceleration(log: EpisodeLog) -> NDArray[np.float64]:
    """Longitudinal acceleration of the ego between consecutive frames up to its collision, [m/s^2].

    Shape (T - 1,) without a collision, (k,) with the first crashed frame ``k``: the speed change of the impact
    itself (and after) is not braking.
    """
    acc = np.diff(log.ego_speed) / log.dt
    k = collision_frame(log)
    return acc if k is None else acc[: max(k - 1, 0)]


def hard_braking(log: EpisodeLog, threshold: float = 4.0) -> dict:
    """Hard braking: deceleration beyond ``threshold`` m/s^2.

    Returns ``events`` (number of separate runs of frames braking harder than the threshold), ``share`` (share of
    frame intervals doing so) and ``max_deceleration`` (m/s^2, >= 0); intervals from the collision on are left
    out (:func:`ego_acceleration`).
    """
    acc = ego_acceleration(log)
    hard = acc < -threshold
    starts = int(np.sum(hard & ~np.concatenate([[False], hard[:-1]]))) if hard.size else 0
    return {
        "events": starts,
        "share": float(hard.mean()) if hard.size else 0.0,
        "max_deceleration": float(max(0.0, -acc.min())) if acc.size else 0.0,
    }


def mean_speed(log: EpisodeLog) -> float:
    """Mean ego speed over the frames [m/s]."""
    return float(np.mean(log.ego_speed))


def arrival(log: EpisodeLog) -> bool:
    """Whether the ego reached its goal without crashing (merge: past the ramp; intersection: out on its exit)."""
    return bool(log.arrived and not log.crashed.any())


def episode_return(log: EpisodeLog) -> float:
    """Sum of the policy-step rewards."""
    return float(np.sum(log.rewards))


def episode_metrics(log: EpisodeLog) -> dict:
    """All per-episode metrics of this module as one flat dict of plain Python scalars (a row of episodes.csv)."""
    col = collision(log)
    brk = hard_braking(log)
    return {
        **col,
        "duration": float(log.n_frames * log.dt),
        "min_ttc_long": min_ttc(log, "longitudinal"),
        "min_ttc_2d": min_ttc(log, "2d"),
        "share_ttc_below_1.5": share_ttc_below(log, 1.5, "longitudinal"),
        "share_ttc2d_below_1.5": share_ttc_below(log, 1.5, "2d"),
        "share_headway_below_1": share_headway_below(log, 1.0),
        "hard_brake_events": brk["events"],
        "hard_brake_share": brk["share"],
        "max_deceleration": brk["max_deceleration"],
        "mean_speed": mean_speed(log),
        "arrived": arrival(log),
        "return": episode_return(log),
    }
