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
  plots and JSON stay finite. PET values are capped the same way (``MAX_PET``).
* Speed, TTC, PET and headway are computed over the *pre-crash* frames only (:func:`pre_crash_frames`): frames
  after an impact would re-encode the collision rate.
* ``decisions[p]``: the frame at which the policy took its ``p``-th decision; ``hidden[decisions[p], m]`` and
  ``visibility[decisions[p], m]`` are what perception reported for that decision.

Outcomes: every episode ends in exactly one of ``crash``, ``arrival`` (goal reached without a crash) or
``timeout`` (neither, when the time limit ended it) -- :func:`outcome`.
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

MAX_PET = 10.0
"""Cap on post-encroachment times, s."""

AVOIDANCE_DECELERATION = 6.0
"""Braking used by :func:`last_avoidable_decision`, m/s^2."""

OUTCOMES = ("crash", "arrival", "timeout")
"""The three ways an episode ends (:func:`outcome`)."""


@dataclass
class EpisodeLog:
    """One episode, frame by frame. Shapes: ``T`` frames, ``M`` other road users, ``P`` policy steps.

    Fields (units in brackets):
        dt: seconds between frames [s].
        ego_xy (T, 2) [m], ego_vxy (T, 2) [m/s], ego_heading (T,) [rad], ego_speed (T,) [m/s, signed].
        ego_vs (T,): ego speed along its own lane direction [m/s].
        ego_size (2,): length, width [m].
        ids (M,): integer id of each other road user: its ``simvis_id`` (unique within the episode, >= 1; the
            ego is 0 and not listed), for vehicles and solid obstacles alike.
        present (T, M) bool; xy (T, M, 2); vxy (T, M, 2); heading (T, M); size (M, 2) length, width.
        same_lane (T, M) bool; s (T, M) [m]; vs (T, M) [m/s] -- see the module docstring.
        visibility (T, M): true visibility share in [0, 1] as the env computed it at the last policy step.
        hidden (T, M) bool: hidden from the ego's perception at the last policy step.
        crashed (T,) bool: the ego has crashed by this frame.
        partner: id of the road user the ego crashed into, or None.
        rewards (P,): reward of each policy step.
        arrived: the ego reached its goal (merge: passed the ramp; intersection: left on its exit lane).
        meta: free-form strings (env id, planner, seed, ...), copied into the episode table.
        decisions (P,) int: frame of each policy decision, increasing; None (hand-built logs): every frame.
        roles: id -> the scenario's name for that road user (the ``<role>_id`` entries of ``info["scenario"]``,
            e.g. ``{1: "lead", 2: "hazard"}`` in the cut-out); empty where the scenario names none.
        ego_lane_change (T,) bool: at this frame the ego's centre is in another lane of the same road segment than
            at the frame before (a lane change, not a new segment of its route); None (hand-built logs): none.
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
    decisions: NDArray[np.int64] | None = None
    roles: dict[int, str] = field(default_factory=dict)
    ego_lane_change: NDArray[np.bool_] | None = None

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
        if self.decisions is None:
            self.decisions = np.arange(n_t, dtype=np.int64)
        self.decisions = _arr("decisions", self.decisions, np.int64).reshape(-1)
        d = self.decisions
        if d.size and (d.min() < 0 or d.max() >= n_t or np.any(np.diff(d) <= 0)):
            raise ValueError(f"EpisodeLog.decisions must be increasing frame indices in [0, {n_t}), got {d.tolist()}")
        logged = set(self.ids.tolist())
        for oid, role in dict(self.roles).items():
            if not isinstance(role, str) or isinstance(oid, bool) or int(oid) != oid or int(oid) not in logged:
                raise ValueError(f"EpisodeLog.roles[{oid!r}] = {role!r}: expected a logged id and a role name")
        self.roles = {int(oid): role for oid, role in self.roles.items()}
        if self.ego_lane_change is None:
            self.ego_lane_change = np.zeros(n_t, bool)
        self.ego_lane_change = _arr("ego_lane_change", self.ego_lane_change, bool)
        if self.ego_lane_change.shape != (n_t,):
            raise ValueError(f"EpisodeLog.ego_lane_change must have shape ({n_t},), got {self.ego_lane_change.shape}")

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


# --------------------------------------------------------------------------------------------- frames, outcome


def collision_frame(log: EpisodeLog) -> int | None:
    """Index of the first frame at which the ego is crashed, or None."""
    hits = np.flatnonzero(log.crashed)
    return int(hits[0]) if hits.size else None


def pre_crash_frames(log: EpisodeLog) -> NDArray[np.int64]:
    """Indices of the frames before the first crashed frame (all frames without a crash; frame 0 at least)."""
    k = collision_frame(log)
    return np.arange(log.n_frames if k is None else max(k, 1))


def outcome(log: EpisodeLog) -> str:
    """How the episode ended: ``"crash"``, ``"arrival"`` (goal reached without a crash) or ``"timeout"``.

    >>> import numpy as np
    >>> log = EpisodeLog(dt=0.1, ego_xy=np.zeros((3, 2)), ego_vxy=np.zeros((3, 2)), ego_heading=np.zeros(3),
    ...                  ego_speed=np.zeros(3), ego_vs=np.zeros(3), ego_size=[5, 2], ids=np.zeros(0),
    ...                  present=np.zeros((3, 0)), xy=np.zeros((3, 0, 2)), vxy=np.zeros((3, 0, 2)),
    ...                  heading=np.zeros((3, 0)), size=np.zeros((0, 2)), same_lane=np.zeros((3, 0)),
    ...                  s=np.zeros((3, 0)), vs=np.zeros((3, 0)), visibility=np.zeros((3, 0)),
    ...                  hidden=np.zeros((3, 0)), crashed=[False, False, False], partner=None, rewards=[0.0])
    >>> outcome(log)
    'timeout'
    """
    if log.crashed.any():
        return "crash"
    return "arrival" if log.arrived else "timeout"


def duration(log: EpisodeLog) -> float:
    """Time from the reset to the last frame [s] (the reset frame itself lasts no time)."""
    return float((log.n_frames - 1) * log.dt)


def time_to_arrival(log: EpisodeLog) -> float | None:
    """Time from the reset to the arrival [s] (the episode ends on arrival), or None without an arrival."""
    return duration(log) if outcome(log) == "arrival" else None


# --------------------------------------------------------------------------------------------- collisions


def collision(log: EpisodeLog, window: float = PRE_COLLISION_WINDOW, low: float = LOW_VISIBILITY) -> dict:
    """Whether the ego collided, when, with whom, and how visible the partner was before.

    The partner's visibility is examined over the frames with ``t_c - window <= t <= t_c`` (``t_c`` the collision
    time) at which it was on the road. Returns a dict:
    ``collided`` (bool), ``collision_time`` (s or None), ``partner`` (id or None),
    ``partner_hidden`` (hidden from perception at some frame of the window), ``partner_min_visibility``
    (minimum true visibility in the window), ``partner_low_visibility`` (that minimum below ``low``, or hidden),
    ``partner_known`` (the env identified the partner), ``partner_role`` (the partner's name in the scenario,
    ``log.roles``, or ``"other"``).
    Without a collision the partner fields are None; a collision whose partner the env could not identify has
    ``partner_known=False`` and the visibility fields None: it counts as *unknown*, never as "not low visibility".
    """
    k = collision_frame(log)
    out = {
        "collided": k is not None,
        "collision_time": None if k is None else float(k * log.dt),
        "partner": None,
        "partner_known": None if k is None else log.partner is not None,
        "partner_hidden": None,
        "partner_min_visibility": None,
        "partner_low_visibility": None,
        "partner_role": None,
    }
    if k is None or log.partner is None:
        return out
    m = _column(log, log.partner)
    t = log.t
    frames = (t >= t[k] - window - 1e-9) & (t <= t[k] + 1e-9) & log.present[:, m]
    out["partner"] = int(log.partner)
    out["partner_role"] = log.roles.get(int(log.partner), "other")
    if not frames.any():
        # Never on the road in the window (cannot happen for a real collision): count it as unseen.
        out.update(partner_hidden=True, partner_min_visibility=0.0, partner_low_visibility=True)
        return out
    hidden = bool(log.hidden[frames, m].any())
    vmin = float(log.visibility[frames, m].min())
    out.update(partner_hidden=hidden, partner_min_visibility=vmin, partner_low_visibility=hidden or vmin < low)
    return out


def _column(log: EpisodeLog, oid: int) -> int:
    return int(np.flatnonzero(log.ids == int(oid))[0])


# --------------------------------------------------------------------------------------------- time to collision


def ttc_longitudinal(log: EpisodeLog, max_ttc: float = MAX_TTC, role: str = "both") -> NDArray[np.float64]:
    """Same-lane longitudinal time-to-collision at each frame, shape (T,) [s], capped at ``max_ttc``.

    For every same-lane user: bumper gap ``|s| - (L_ego + L_other) / 2`` divided by the closing speed (ego faster than
    a leader, or a follower faster than the ego); the minimum over users. An overlapping pair (gap <= 0) has TTC 0.
    ``role``: ``"leader"`` (users ahead only: the ego's own conflicts), ``"follower"`` (users behind: conflicts the
    ego suffers), or ``"both"``.
    """
    if role not in ("both", "leader", "follower"):
        raise ValueError(f"TTC role must be 'both', 'leader' or 'follower', got {role!r}")
    gap = np.abs(log.s) - 0.5 * (log.ego_size[0] + log.size[None, :, 0])
    ahead = log.s >= 0
    closing = np.where(ahead, log.ego_vs[:, None] - log.vs, log.vs - log.ego_vs[:, None])
    with np.errstate(divide="ignore", invalid="ignore"):
        ttc = np.where(closing > 0, gap / closing, np.inf)
    ttc = np.where(gap <= 0, 0.0, ttc)
    keep = log.present & log.same_lane
    if role == "leader":
        keep &= ahead
    elif role == "follower":
        keep &= ~ahead
    ttc = np.where(keep, ttc, np.inf)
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


def _projections(ego_xy, ego_heading, ego_size, xy, heading, size):
    """The separating-axis projections of the ego's footprints (T) and the others' (T, M) on the four edge normals
    of each pair: ``axes`` (T, M, 4, 2) and the intervals ``e_lo, e_hi, o_lo, o_hi`` (T, M, 4)."""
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
    return axes, pe.min(-1), pe.max(-1), po.min(-1), po.max(-1)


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
    heading = np.asarray(heading, float)
    axes, e_lo, e_hi, o_lo, o_hi = _projections(ego_xy, ego_heading, ego_size, xy, heading, size)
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


def footprints_overlap(ego_xy: NDArray, ego_heading: NDArray, ego_size: NDArray, xy: NDArray, heading: NDArray,
                       size: NDArray) -> NDArray[np.bool_]:
    """Whether the ego's footprint and each other footprint overlap now, ``(T, M)``: the shapes of
    :func:`constant_velocity_ttc` without the velocities, and exactly ``constant_velocity_ttc(...) == 0`` at zero
    relative velocity (the same projections; only the motion is skipped).

    >>> footprints_overlap(np.zeros((1, 2)), np.zeros(1), np.array([4.0, 2.0]),
    ...                    np.array([[[3.0, 0.0], [5.0, 0.0]]]), np.zeros((1, 2)), np.array([[4.0, 2.0]] * 2))
    array([[ True, False]])
    """
    heading = np.asarray(heading, float)
    _, e_lo, e_hi, o_lo, o_hi = _projections(ego_xy, ego_heading, ego_size, xy, heading, size)
    return ((o_lo < e_hi) & (o_hi > e_lo)).all(-1)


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




def _path_table(xy: NDArray, heading: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """The polyline :func:`path_position` interpolates: points that advance (N', 2), unwrapped headings, arc
    lengths. Built once per path, so that a path evaluated many times (:func:`path_ttc`) is prepared once."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    heading = np.unwrap(np.asarray(heading, float).reshape(-1))
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    keep = np.concatenate([[True], np.diff(arc) > 1e-9])
    return xy[keep], heading[keep], arc[keep]


def _path_at(table: tuple[NDArray, NDArray, NDArray], s: NDArray) -> tuple[NDArray, NDArray]:
    """:func:`path_position` on a prepared :func:`_path_table`."""
    xy, heading, arc = table
    s = np.maximum(np.asarray(s, float), 0.0)
    if arc.size == 1:
        pos = xy[0] + s[:, None] * np.stack([np.cos(heading[0]), np.sin(heading[0])])[None]
        return pos, np.full(s.shape, heading[0])
    pos = np.stack([np.interp(s, arc, xy[:, 0]), np.interp(s, arc, xy[:, 1])], -1)
    head = np.interp(s, arc, heading)
    beyond = s > arc[-1]
    d = np.array([np.cos(heading[-1]), np.sin(heading[-1])])
    pos[beyond] = xy[-1] + (s[beyond] - arc[-1])[:, None] * d
    return pos, head


def path_position(xy: NDArray, heading: NDArray, s: NDArray) -> tuple[NDArray, NDArray]:
    """Positions (K, 2) and headings (K,) at arc lengths ``s`` (K,) along the path through the points ``xy`` (N, 2).

    ``heading`` (N,) are the headings at the points; points that do not advance (a standing vehicle) are merged.
    Beyond the last point the path goes on straight along the last heading; ``s < 0`` is clipped to 0.

    >>> xy = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    >>> p, h = path_position(xy, np.array([0.0, 0.0, np.pi / 2]), np.array([5.0, 15.0, 25.0]))
    >>> p.round(6).tolist(), h.round(6).tolist()
    ([[5.0, 0.0], [10.0, 5.0], [10.0, 15.0]], [0.0, 0.785398, 1.570796])
    """
    return _path_at(_path_table(xy, heading), s)


def _contact_reach(ego_size: NDArray, size: NDArray) -> NDArray[np.float64]:
    """The centre distance beyond which two footprints cannot overlap: the sum of their circumradii, per row of
    ``size`` (..., 2)."""
    size = np.asarray(size, float)
    return 0.5 * (np.hypot(*np.asarray(ego_size, float)) + np.hypot(size[..., 0], size[..., 1]))


def path_ttc(log: EpisodeLog, frames: NDArray | None = None, max_ttc: float = MAX_TTC,
             step: float = 0.1) -> NDArray[np.float64]:
    """Path-based time-to-collision at ``frames`` (default: the policy decisions before any crash), [s].

    At frame ``t`` the ego drives along its route -- the path it really took from ``t`` on -- and every other
    user along its predicted path -- the path it really took from ``t`` on (both go on straight after the log,
    or after the crash, ends) -- each at its speed at ``t``. The TTC is the first time their footprints overlap
    (searched on a ``step`` grid, then refined to 1e-3 s by bisection), 0 if they overlap at ``t``, capped at
    ``max_ttc``. Unlike :func:`ttc_2d` this sees a conflict with a vehicle that is about to turn across the
    ego's route. Minimum over users; shape ``(len(frames),)``.
    """
    pre = pre_crash_frames(log)
    end = int(pre[-1]) + 1
    if frames is None:
        frames = log.decisions[log.decisions < end]
    frames = np.asarray(frames, dtype=np.int64).reshape(-1)
    taus = np.arange(0.0, max_ttc + 0.5 * step, step)
    out = np.full(frames.size, float(max_ttc))
    for i, t in enumerate(frames):
        ego_v = max(float(np.hypot(*log.ego_vxy[t])), 0.0)
        users, paths, speeds = [], [], []
        for m in np.flatnonzero(log.present[t]):
            v_o = float(np.hypot(*log.vxy[t, m]))
            reach = float(_contact_reach(log.ego_size, log.size[m]))
            if np.hypot(*(log.xy[t, m] - log.ego_xy[t])) > (ego_v + v_o) * max_ttc + reach:
                continue  # cannot meet within max_ttc along any paths at these speeds
            alive = log.present[t:end, m]
            n = int(np.argmin(alive)) if not alive.all() else alive.size  # contiguous presence from t
            users.append(m)
            paths.append(_path_table(log.xy[t: t + n, m], log.heading[t: t + n, m]))
            speeds.append(v_o)
        if users:
            ego_path = _path_table(log.ego_xy[t:end], log.ego_heading[t:end])
            ttc = _first_contacts(ego_path, ego_v, log.ego_size, paths, np.array(speeds), log.size[users], taus)
            out[i] = min(out[i], float(ttc.min()))
    return out


def _first_contacts(ego_path, ego_v: float, ego_size: NDArray, paths: list, speeds: NDArray, sizes: NDArray,
                    taus: NDArray) -> NDArray[np.float64]:
    """First overlap time (J,) of the ego's path with each of ``J`` other paths (prepared :func:`_path_table`\\ s,
    ``speeds`` (J,), footprint ``sizes`` (J, 2)): the first ``taus`` grid point at which they overlap, refined by
    bisection to 1e-3 s; 0 if they overlap at once, ``inf`` if never on the grid. Every user's search runs beside
    the others' (one footprint test per step for all of them); each bisection is the one a user alone would run."""
    n_j = len(paths)
    pe, he = _path_at(ego_path, ego_v * taus)  # on the grid the ego's poses are shared by every user
    poses = [_path_at(p, v * taus) for p, v in zip(paths, speeds)]
    po, ho = np.stack([q[0] for q in poses], 1), np.stack([q[1] for q in poses], 1)  # (K, J, 2), (K, J)
    # Only where the centres are within the two circumradii can the footprints overlap: the separating-axis test
    # runs on those (grid step, user) pairs alone (a margin far above rounding keeps every true overlap in).
    reach = _contact_reach(ego_size, sizes)  # (J,)
    near = np.hypot(po[..., 0] - pe[:, None, 0], po[..., 1] - pe[:, None, 1]) <= reach[None] + 1e-6
    hit = np.zeros(near.shape, bool)  # (K, J)
    kk, jj = np.nonzero(near)
    if kk.size:
        hit[kk, jj] = footprints_overlap(pe[kk], he[kk], ego_size, po[kk, jj][:, None], ho[kk, jj][:, None],
                                         sizes[jj][:, None])[:, 0]
    out = np.full(n_j, np.inf)
    any_hit = hit.any(0)
    k = np.argmax(hit, 0)
    out[any_hit & (k == 0)] = 0.0
    refine = np.flatnonzero(any_hit & (k > 0))
    if refine.size:
        lo, hi = taus[k[refine] - 1], taus[k[refine]]
        sub_paths, sub_speeds, sub_sizes = [paths[j] for j in refine], speeds[refine], sizes[refine]
        active = hi - lo > 1e-3
        while active.any():
            idx = np.flatnonzero(active)
            mid = 0.5 * (lo[idx] + hi[idx])
            pe, he = _path_at(ego_path, ego_v * mid)
            poses = [_path_at(sub_paths[j], sub_speeds[j] * mid[a:a + 1]) for a, j in enumerate(idx)]
            po, ho = np.stack([q[0][0] for q in poses]), np.array([q[1][0] for q in poses])
            got = footprints_overlap(pe, he, ego_size, po[:, None], ho[:, None], sub_sizes[idx][:, None])[:, 0]
            hi[idx] = np.where(got, mid, hi[idx])
            lo[idx] = np.where(got, lo[idx], mid)
            active = hi - lo > 1e-3
        out[refine] = hi
    return out


def min_ttc(log: EpisodeLog, kind: str = "longitudinal", max_ttc: float = MAX_TTC) -> float:
    """Minimum TTC over the pre-crash frames [s], capped at ``max_ttc``.

    ``kind``: ``"longitudinal"`` (same lane, leaders and followers), ``"leader"``, ``"follower"``, ``"2d"``
    (constant velocity) or ``"path"`` (:func:`path_ttc`, at the policy decisions).
    """
    return float(_ttc(log, kind, max_ttc).min(initial=max_ttc))


def share_ttc_below(log: EpisodeLog, threshold: float = 1.5, kind: str = "longitudinal") -> float:
    """Share of pre-crash frames (= share of time; for ``"path"``: of decisions) with TTC below ``threshold`` s."""
    ttc = _ttc(log, kind, MAX_TTC)
    return float(np.mean(ttc < threshold)) if ttc.size else 0.0


_TTC_KINDS = ("longitudinal", "leader", "follower", "2d", "path")


def _ttc(log: EpisodeLog, kind: str, max_ttc: float) -> NDArray[np.float64]:
    pre = pre_crash_frames(log)
    if kind == "longitudinal":
        return ttc_longitudinal(log, max_ttc)[pre]
    if kind in ("leader", "follower"):
        return ttc_longitudinal(log, max_ttc, role=kind)[pre]
    if kind == "2d":
        return ttc_2d(log, max_ttc)[pre]
    if kind == "path":
        return path_ttc(log, max_ttc=max_ttc)
    raise ValueError(f"TTC kind must be one of {_TTC_KINDS}, got {kind!r}")


# --------------------------------------------------------------------------------------------- PET


def post_encroachment_time(log: EpisodeLog, min_angle_deg: float = 30.0, max_pet: float = MAX_PET) -> dict:
    """Post-encroachment time (PET) at the conflict zone with each crossing user, over the pre-crash frames.

    The conflict zone of the ego and a user is where their footprints' tracks overlap; the PET is the time from
    the first of them leaving it to the second entering it: the smallest ``|t_e - t_o|`` over frames ``t_e`` of
    the ego and ``t_o`` of the user at which the two footprints overlap (exact up to one frame at each end,
    i.e. within ``2 dt``). Only crossing encounters count: headings at the two frames differ by more than
    ``min_angle_deg`` (a same-lane follower's PET would be its headway). Returns ``{"pet": min over users
    (capped at max_pet), "partner": id of that user or None, "per_user": {id: pet}}``.
    """
    pre = pre_crash_frames(log)
    t = log.t
    cos_min = np.cos(np.radians(min_angle_deg))
    per_user: dict[int, float] = {}
    for m in range(log.ids.size):
        jo = pre[log.present[pre, m]]
        if jo.size == 0:
            continue
        reach = float(_contact_reach(log.ego_size, log.size[m]))
        d = np.linalg.norm(log.ego_xy[pre][:, None] - log.xy[jo, m][None], axis=-1)  # (Te, To)
        dh = np.cos(log.ego_heading[pre][:, None] - log.heading[jo, m][None])
        ie, io = np.nonzero((d < reach) & (np.abs(dh) < cos_min))
        if ie.size == 0:
            continue
        fe, fo = pre[ie], jo[io]
        hit = footprints_overlap(log.ego_xy[fe], log.ego_heading[fe], log.ego_size, log.xy[fo, m][:, None],
                                 log.heading[fo, m][:, None], log.size[m][None, None])[:, 0]
        if hit.any():
            per_user[int(log.ids[m])] = float(min(np.abs(t[fe[hit]] - t[fo[hit]]).min(), max_pet))
    if not per_user:
        return {"pet": float(max_pet), "partner": None, "per_user": {}}
    best = min(per_user, key=per_user.get)
    return {"pet": per_user[best], "partner": best, "per_user": per_user}


# --------------------------------------------------------------------------------------------- last avoidable decision


def braking_avoids(log: EpisodeLog, frame: int, partner: int, deceleration: float = AVOIDANCE_DECELERATION,
                   margin: float = 2.0) -> bool:
    """Whether braking at ``deceleration`` m/s^2 from ``frame`` on, along the ego's path, avoids ``partner``.

    The ego keeps its recorded path (before the crash, then straight on) and brakes from its speed at ``frame`` to
    a standstill, where it stays; the partner does not react: it moves as recorded up to the frame before the
    crash and at its last pre-crash velocity after. Checked at every frame until ``margin`` seconds after the
    ego has stopped. True when their footprints never overlap.
    """
    k = collision_frame(log)
    end = log.n_frames if k is None else max(k, 1)
    m = _column(log, partner)
    v = max(float(np.hypot(*log.ego_vxy[frame])), 0.0)
    t_stop = v / deceleration
    tau = np.arange(0.0, t_stop + margin + 0.5 * log.dt, log.dt)
    s = np.where(tau < t_stop, v * tau - 0.5 * deceleration * tau**2, 0.5 * v * t_stop)
    pe, he = path_position(log.ego_xy[frame:end], log.ego_heading[frame:end], s)
    f = frame + np.arange(tau.size)
    last = end - 1
    rec = np.minimum(f, last)
    po = log.xy[rec, m] + np.clip(f - last, 0, None)[:, None] * log.dt * log.vxy[last, m]
    ho = log.heading[rec, m]
    present = log.present[rec, m]
    hit = footprints_overlap(pe, he, log.ego_size, po[:, None], ho[:, None], log.size[m][None, None])[:, 0]
    return not bool(np.any(hit & present))


def last_avoidable_decision(log: EpisodeLog, deceleration: float = AVOIDANCE_DECELERATION) -> dict:
    """Was the collision partner hidden at the last policy step from which braking would have avoided the crash?

    Looks back from the collision over the policy decisions (``log.decisions``); the last one from which
    :func:`braking_avoids` holds is the *last avoidable decision*. Pure function of a recorded log.

    Returns ``{"status", "decision", "time", "partner_hidden", "partner_visibility"}``:

    * ``status``: ``"no_collision"``, ``"unknown_partner"`` (the env could not identify the partner),
      ``"unavoidable"`` (no decision before the crash could avoid it by braking) or ``"avoidable"``;
    * ``decision``: index ``p`` into ``log.decisions``, ``time``: its time [s];
    * ``partner_hidden``: the partner was hidden from perception at that decision (or not on the road yet);
      ``partner_visibility``: its true visibility then (0 when not on the road). None unless ``"avoidable"``.
    """
    out = {"status": "no_collision", "decision": None, "time": None, "partner_hidden": None,
           "partner_visibility": None}
    k = collision_frame(log)
    if k is None:
        return out
    if log.partner is None:
        out["status"] = "unknown_partner"
        return out
    m = _column(log, log.partner)
    out["status"] = "unavoidable"
    for p in np.flatnonzero(log.decisions < k)[::-1]:
        f = int(log.decisions[p])
        if braking_avoids(log, f, int(log.partner), deceleration):
            on_road = bool(log.present[f, m])
            out.update(status="avoidable", decision=int(p), time=float(f * log.dt),
                       partner_hidden=bool(log.hidden[f, m]) if on_road else True,
                       partner_visibility=float(log.visibility[f, m]) if on_road else 0.0)
            break
    return out


# --------------------------------------------------------------------------------------------- lane changes


def lane_changes(log: EpisodeLog) -> dict:
    """The ego's lane changes: ``{"lane_changes": count, "first_lane_change_time": s since the reset or None}``.

    A lane change is a frame at which the ego's centre has crossed into another lane of the same road segment
    (``log.ego_lane_change``, set by the recorder), so the time is when it crossed, not when it decided.
    """
    frames = np.flatnonzero(log.ego_lane_change)
    return {"lane_changes": int(frames.size),
            "first_lane_change_time": float(frames[0] * log.dt) if frames.size else None}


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
    """Share of pre-crash time with a time headway strictly below ``threshold`` seconds."""
    return float(np.mean(time_headway(log)[pre_crash_frames(log)] < threshold))


def ego_acceleration(log: EpisodeLog) -> NDArray[np.float64]:
    """Longitudinal acceleration of the ego between consecutive frames up to its collision, [m/s^2].

    Shape (T - 1,) without a collision, (k - 1,) with the first crashed frame ``k``: the speed change of the
    impact itself (and after) is not braking.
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
    """Mean ego speed over the pre-crash frames [m/s]."""
    return float(np.mean(log.ego_speed[pre_crash_frames(log)]))


def arrival(log: EpisodeLog) -> bool:
    """Whether the ego reached its goal without crashing (merge: past the ramp; intersection: out on its exit)."""
    return outcome(log) == "arrival"


def episode_return(log: EpisodeLog) -> float:
    """Sum of the policy-step rewards."""
    return float(np.sum(log.rewards))


def episode_metrics(log: EpisodeLog) -> dict:
    """All per-episode metrics of this module as one flat dict of plain Python scalars (a row of episodes.csv)."""
    col = collision(log)
    brk = hard_braking(log)
    lad = last_avoidable_decision(log)
    pet = post_encroachment_time(log)
    return {
        **col,
        "outcome": outcome(log),
        "duration": duration(log),
        "time_to_arrival": time_to_arrival(log),
        "lad_status": lad["status"],
        "lad_time": lad["time"],
        "lad_partner_hidden": lad["partner_hidden"],
        "lad_partner_visibility": lad["partner_visibility"],
        "min_ttc_long": min_ttc(log, "longitudinal"),
        "min_ttc_leader": min_ttc(log, "leader"),
        "min_ttc_follower": min_ttc(log, "follower"),
        "min_ttc_2d": min_ttc(log, "2d"),
        "min_ttc_path": min_ttc(log, "path"),
        "min_pet": pet["pet"],
        "share_ttc_below_1.5": share_ttc_below(log, 1.5, "longitudinal"),
        "share_ttc2d_below_1.5": share_ttc_below(log, 1.5, "2d"),
        "share_headway_below_1": share_headway_below(log, 1.0),
        "hard_brake_events": brk["events"],
        "hard_brake_share": brk["share"],
        "max_deceleration": brk["max_deceleration"],
        **lane_changes(log),
        "mean_speed": mean_speed(log),
        "arrived": arrival(log),
        "return": episode_return(log),
    }
