"""A planner that reads the visibility column as ``perception="calibrated"`` means it: how far to trust a row.

Under ``perception="calibrated"`` (:mod:`envs.calibrated`) a row's reported visibility predicts, through the
calibration table (``simvis/data/perception_calibration.json``, per visibility bin and range bin):

* how far its position and speed are off (``position_sigma_m``; speed noise is ``speed_noise_gain`` times it);
* how likely it is to be missed next frame (``recall``): a missed object is not updated until it is seen again,
  so the planner reacts to it late;
* whether it is already a coasting track: rows the perception keeps from memory report visibility exactly 0, a
  constant-velocity prediction of up to ``track_memory_s`` seconds.

:class:`CalibratedVisibilityPlanner` (``"visibility-calibrated"``) is IDM + MOBIL
(:class:`agents.rule_based.IDMMobilPlanner`) driving on a *belief* built from the observation instead of the
observation itself:

1. **Uncertainty per row.** Staleness ``tau``: the time the row may go without fresh sensor evidence -- the
   expected wait for the next detection ``dt (1 - p) / p`` at the bin's recall ``p``, capped at
   ``track_memory_s``; for a coasting row (reported visibility 0) the time since the planner last saw it with
   visibility > 0 (``track_memory_s`` if it never did; at most ``track_memory_s`` while the row is listed; a
   phantom's keeps growing). With ``a``, the 1-sigma of an unseen vehicle's
   acceleration (``accel_sigma``), the along-track position and the speed standard deviations are
   ``sqrt(sigma_p^2 + (a tau^2 / 2)^2)`` and ``sqrt(sigma_v^2 + (a tau)^2)``; across the track it is ``sigma_p``.
2. **Excess over a fully visible row.** Margins are ``k`` times the excess of these deviations over those of a
   row of the top visibility bin at the same range (``k``: ``margin_k``). A fully visible row gets no margin,
   so the planner *is* IDM + MOBIL around what it sees well; margins grow as visibility falls.
3. **Margins.** Each row's footprint grows by its along-track margin front and back and by its cross-track
   margin on either side. That footprint is what IDM's bumper gap (so the jam gap grows by the margin), MOBIL's
   lead and follower gaps, and the conflict check's overlap test use. IDM's time gap behind a row is
   ``time_gap + k (min(tau, track_memory_s) - tau_ref)``: a late reaction to its braking needs more headway.
4. **Nearer and faster.** A row's near edge is nearer by its margin (3.). Its speed is changed by its speed
   margin in the direction that closes on the ego: a leader (ahead, heading within 45 degrees of the ego's) is
   taken as slower, every other row (crossing, oncoming, behind) as faster along its heading.
5. **Phantoms.** Rows are matched over time by predicted position (constant velocity, optimal assignment
   within ``match_gate_m``). A row whose last reported visibility was below ``phantom_visibility`` and that is
   no longer listed stays in the belief as a *phantom* for ``phantom_s`` seconds: constant-velocity prediction,
   visibility 0, staleness growing with its age (so do its margins, up to ``max_margin_m``).
6. **Only more cautious** (``cautious_only``): bigger footprints can make IDM + MOBIL's conflict check reject
   the slower candidates and keep a faster one (passing ahead of a crossing vehicle). With ``cautious_only`` the
   action is never bolder than the one IDM + MOBIL takes on the raw observation (:func:`no_bolder`): uncertainty
   may take options away, never add a faster one.

With ``visibility_feature="constant"`` or ``"off"`` the column carries no information and the planner is IDM +
MOBIL exactly (same actions on the same seeds; tested): the control arm of the study.

Tuned on training seeds (docs/planners.md, ``results/planner_tuning``): no point of the grid is measurably safer
than IDM + MOBIL on ``simvis/intersection-fast-v0`` or ``simvis/cutout-v0`` under ``calibrated``; the defaults
(``margin_k=1``, ``phantom_s=2``) are its best point, not worse on 80 fresh seeds.

>>> import gymnasium as gym
>>> import envs
>>> env = gym.make("simvis/intersection-fast-v0", config={"perception": "calibrated"})
>>> planner = make_calibrated_planner(env, margin_k=2.0, phantom_s=2.0)
>>> obs, _ = env.reset(seed=3)
>>> planner(obs) in env.unwrapped.action_type.actions_indexes.values()
True
>>> planner.params.margin_k, planner.informative
(2.0, True)
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from envs.calibrated import Calibration, load_calibration
from envs.perception import resolve_perception_config
from simvis.boxes import wrap_angle

from .observation import Perceived, decode, kinematics_settings
from .params import check_number_fields
from .rule_based import IDMMobilPlanner, IDMParams

#: The perception keys the planner reads from the env (their ``envs.calibrated`` defaults otherwise).
_PERCEPTION_DEFAULTS = {"calibration": None, "track_memory_s": 1.0, "speed_noise_gain": 1.0}

#: A row heading within this angle of the ego's and ahead of it is a leader (slower is the unsafe error).
LEADER_ANGLE = np.deg2rad(45.0)


@dataclass(frozen=True)
class CalibratedParams:
    """Parameters of :class:`CalibratedVisibilityPlanner` (module docstring; metres, seconds, m/s^2).

    ``margin_k`` (1.0)
        Margins are ``margin_k`` standard deviations of a row's error in excess of a fully visible row's. The
        default is the tuning grid's best point (docs/planners.md, ``results/planner_tuning``).
    ``phantom_s`` (2.0)
        How long a vanished row is kept as a phantom after it left the observation.
    ``phantom_visibility`` (0.4)
        A vanished row becomes a phantom if its last reported visibility was below this (coasting rows report 0);
        a well visible row that vanishes has left the sensor's range or the observation, not gone into hiding.
    ``accel_sigma`` (2.0)
        1-sigma of an unseen vehicle's acceleration along its heading (m/s^2); highway-env's vehicles brake at up
        to 5 m/s^2 (IDM's ``b``), so ``margin_k = 2`` covers most of that.
    ``match_gate_m`` (4.0)
        Largest distance between a track's prediction and a row for the two to be the same object (plus the
        prediction's own growth ``accel_sigma * age^2 / 2``).
    ``max_margin_m`` (10.0)
        Cap on any along-track margin (a phantom's grows with its age).
    ``calibration`` (None)
        Calibration file or name (``envs.calibrated.NAMED_CALIBRATIONS``); None: the env's
        ``perception_config["calibration"]`` (itself None: the shipped one).
    ``track_memory_s``, ``speed_noise_gain`` (None)
        None: the env's ``perception_config`` values under ``calibrated``, else ``envs.calibrated``'s defaults.
    ``cautious_only`` (False)
        Never act bolder than IDM + MOBIL on the raw observation would (module docstring, step 6).
    """

    margin_k: float = 1.0
    phantom_s: float = 2.0
    phantom_visibility: float = 0.4
    accel_sigma: float = 2.0
    match_gate_m: float = 4.0
    max_margin_m: float = 10.0
    calibration: str | None = None
    track_memory_s: float | None = None
    speed_noise_gain: float | None = None
    cautious_only: bool = False

    def __post_init__(self) -> None:
        v = self.cautious_only
        if not isinstance(v, bool) and v in (0, 1):  # the study's arm parameters are floats
            object.__setattr__(self, "cautious_only", bool(v))
        elif not isinstance(v, bool):
            raise ValueError(f"CalibratedParams.cautious_only = {v!r}: must be True or False (or 1 / 0)")
        if self.calibration is not None and not isinstance(self.calibration, str):
            raise ValueError(f"CalibratedParams.calibration = {self.calibration!r}: must be a file path or None")
        check_number_fields(self, positive=("match_gate_m",), optional=("track_memory_s", "speed_noise_gain"),
                            skip=("cautious_only", "calibration"))


@dataclass
class Belief(Perceived):
    """The rows a :class:`CalibratedVisibilityPlanner` drives on: listed rows (then phantoms) with their margins.

    Besides :class:`agents.observation.Perceived`'s arrays (inflated footprints, adjusted velocities):
    ``staleness`` [s] (``tau``), ``time_gap_extra`` [s] (added to IDM's time gap behind the row),
    ``margin_lon`` / ``margin_lat`` [m] (footprint growth per side), ``phantom`` (bool).
    """

    staleness: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    time_gap_extra: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    margin_lon: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    margin_lat: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    phantom: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, bool))


def staleness(visibility: NDArray, distance: NDArray, cal: Calibration, dt: float, track_memory_s: float,
              coasting_age: NDArray | None = None) -> NDArray[np.float64]:
    """Time [s] each row may go without fresh sensor evidence (module docstring, step 1).

    ``coasting_age``: for rows with visibility 0, the time since they were last seen with visibility > 0 (NaN:
    unknown, taken as ``track_memory_s``).

    >>> cal = load_calibration()
    >>> tau = staleness(np.array([1.0, 0.1, 0.0]), np.array([10.0, 10.0, 10.0]), cal, dt=1.0, track_memory_s=1.0)
    >>> bool(tau[0] < tau[1] <= tau[2] == 1.0)
    True
    """
    vis = np.asarray(visibility, float)
    iv, ir = cal.bins(vis, np.asarray(distance, float))
    p = np.clip(cal.recall[iv, ir], 1e-6, 1.0)
    tau = np.minimum(dt * (1.0 - p) / p, track_memory_s)
    coast = vis <= 0.0
    age = np.full(vis.shape, np.nan) if coasting_age is None else np.asarray(coasting_age, float)
    return np.where(coast, np.where(np.isnan(age), track_memory_s, age), tau)


def listed_staleness(tau: NDArray, track_memory_s: float) -> NDArray[np.float64]:
    """Staleness of rows the perception lists: at most ``track_memory_s`` (it drops older tracks; a listed row
    reporting 0 for longer was detected and reported 0 after its error, not coasting)."""
    return np.minimum(np.asarray(tau, float), track_memory_s)


def error_sd(tau: NDArray, sigma_p: NDArray, sigma_v: NDArray, accel_sigma: float) -> tuple[NDArray, NDArray]:
    """Along-track position and speed standard deviations after ``tau`` seconds without evidence (step 1)."""
    tau = np.asarray(tau, float)
    pos = np.hypot(sigma_p, 0.5 * accel_sigma * tau**2)
    spd = np.hypot(sigma_v, accel_sigma * tau)
    return pos, spd


def margins(visibility: NDArray, distance: NDArray, tau: NDArray, cal: Calibration, p: CalibratedParams, dt: float,
            track_memory_s: float, speed_noise_gain: float) -> dict:
    """Per-row margins (module docstring, steps 1-3): ``lon``, ``lat`` [m], ``speed`` [m/s], ``time_gap`` [s].

    Each is ``margin_k`` times the row's error in excess of a row of the top visibility bin at the same range.

    >>> cal = load_calibration()
    >>> vis, r = np.array([1.0, 0.5, 0.1]), np.full(3, 15.0)
    >>> tau = staleness(vis, r, cal, 1.0, 1.0)
    >>> m = margins(vis, r, tau, cal, CalibratedParams(margin_k=2.0), 1.0, 1.0, 1.0)
    >>> float(m["lon"][0]), bool(m["lon"][0] < m["lon"][1] < m["lon"][2])
    (0.0, True)
    """
    vis = np.asarray(visibility, float)
    dist = np.asarray(distance, float)
    iv, ir = cal.bins(vis, dist)
    top = np.full_like(iv, cal.recall.shape[0] - 1)
    sp = cal.position_sigma_m[iv, ir]
    sp_ref = cal.position_sigma_m[top, ir]
    tau_ref = staleness(np.ones_like(vis), dist, cal, dt, track_memory_s)
    pos, spd = error_sd(tau, sp, speed_noise_gain * sp, p.accel_sigma)
    pos_ref, spd_ref = error_sd(tau_ref, sp_ref, speed_noise_gain * sp_ref, p.accel_sigma)
    k = p.margin_k
    return {
        "lon": np.minimum(k * np.maximum(pos - pos_ref, 0.0), p.max_margin_m),
        "lat": np.minimum(k * np.maximum(sp - sp_ref, 0.0), p.max_margin_m),
        "speed": k * np.maximum(spd - spd_ref, 0.0),
        # the perception's extra reaction delay, at most the track memory (older evidence is covered by "lon")
        "time_gap": k * np.maximum(np.minimum(tau, track_memory_s) - tau_ref, 0.0),
    }


def closing_velocity(xy: NDArray, vxy: NDArray, heading: NDArray, extra_speed: NDArray, ego_xy: NDArray,
                     ego_heading: float) -> NDArray[np.float64]:
    """Velocities changed by ``extra_speed`` in the direction that closes on the ego (module docstring, step 4).

    Leaders (ahead of the ego, heading within :data:`LEADER_ANGLE` of its) slow down (not below 0), all others
    speed up along their heading.

    >>> v = closing_velocity(np.array([[20.0, 0.0], [0.0, 30.0]]), np.array([[10.0, 0.0], [0.0, -8.0]]),
    ...                      np.array([0.0, -np.pi / 2]), np.array([2.0, 2.0]), np.zeros(2), 0.0)
    >>> v.round(6).tolist()
    [[8.0, 0.0], [0.0, -10.0]]
    """
    xy, vxy = np.asarray(xy, float).reshape(-1, 2), np.asarray(vxy, float).reshape(-1, 2)
    heading = np.asarray(heading, float)
    d = np.array([np.cos(ego_heading), np.sin(ego_heading)])
    ahead = (xy - np.asarray(ego_xy, float)) @ d > 0
    leader = ahead & (np.abs(wrap_angle(heading - ego_heading)) < LEADER_ANGLE)
    speed = np.hypot(vxy[:, 0], vxy[:, 1])
    new = np.where(leader, np.maximum(speed - extra_speed, 0.0), speed + extra_speed)
    unit = np.stack([np.cos(heading), np.sin(heading)], -1)
    # keep the reported direction of motion where there is one (the heading is noisier than the velocity here)
    moving = speed > 1e-6
    unit[moving] = vxy[moving] / speed[moving, None]
    return unit * new[:, None]


@dataclass
class _Track:
    xy: NDArray
    vxy: NDArray
    heading: float
    length: float
    width: float
    visibility: float
    seen: float  # time of the last observation that listed it
    evidence: float  # time it was last listed with visibility > 0 (NaN: never by this planner)

    def predict(self, t: float) -> NDArray:
        return self.xy + self.vxy * (t - self.seen)


class PhantomTracker:
    """Rows matched over time by predicted position; vanished low-visibility rows kept as phantoms.

    >>> tr = PhantomTracker(CalibratedParams(phantom_s=2.0))
    >>> row = Perceived(np.array([[30.0, 0.0]]), np.array([[10.0, 0.0]]), np.zeros(1), np.full(1, 5.0),
    ...                 np.full(1, 2.0), np.zeros(1), True)
    >>> empty = Perceived(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0), True)
    >>> _ = tr.update(row, 0.0)
    >>> [p.xy.tolist() for p in tr.update(empty, 1.0)]
    [[40.0, 0.0]]
    >>> tr.update(empty, 3.5)
    []
    """

    def __init__(self, params: CalibratedParams) -> None:
        self.p = params
        self.tracks: list[_Track] = []
        self.last_time: float | None = None
        self._before: tuple[list[_Track], float | None] = ([], None)
        #: For each row of the last update, the time since it was last seen with visibility > 0 (NaN: unknown).
        self.row_coasting_age = np.zeros(0)

    def reset(self) -> None:
        self.tracks, self.last_time, self._before = [], None, ([], None)
        self.row_coasting_age = np.zeros(0)

    def update(self, perceived: Perceived, t: float) -> list[_Track]:
        """Match ``perceived``'s rows at time ``t`` to the tracks; returns the phantoms (tracks not listed now).

        Calling it again at the same ``t`` redoes that update (idempotent); an earlier ``t`` starts afresh (a new
        episode).
        """
        if self.last_time is not None and t < self.last_time - 1e-9:
            self.reset()
        if self.last_time is not None and abs(t - self.last_time) <= 1e-9:
            tracks, self.last_time = [_copy(x) for x in self._before[0]], self._before[1]
        else:
            tracks = self.tracks
            self._before = ([_copy(x) for x in tracks], self.last_time)
        n = len(perceived)
        matched_track = np.full(n, -1)
        if n and tracks:
            pred = np.array([x.predict(t) for x in tracks])
            age = np.array([t - x.seen for x in tracks])
            gate = self.p.match_gate_m + 0.5 * self.p.accel_sigma * age**2
            cost = np.linalg.norm(perceived.xy[:, None, :] - pred[None], axis=-1)
            big = 1e6
            rows, cols = linear_sum_assignment(np.where(cost <= gate[None], cost, big))
            for r, c in zip(rows, cols, strict=True):
                if cost[r, c] <= gate[c]:
                    matched_track[r] = c
        new_tracks, coasting_age = [], np.full(n, np.nan)
        for r in range(n):
            old = tracks[matched_track[r]] if matched_track[r] >= 0 else None
            vis = float(perceived.visibility[r])
            evidence = t if vis > 0 else (np.nan if old is None else old.evidence)
            coasting_age[r] = t - evidence if vis <= 0 else 0.0
            new_tracks.append(_Track(perceived.xy[r].copy(), perceived.vxy[r].copy(), float(perceived.heading[r]),
                                     float(perceived.length[r]), float(perceived.width[r]), vis, t, evidence))
        used = set(int(c) for c in matched_track if c >= 0)
        phantoms = [
            x for i, x in enumerate(tracks)
            if i not in used and x.visibility < self.p.phantom_visibility and t - x.seen <= self.p.phantom_s + 1e-9
        ]
        self.tracks = new_tracks + phantoms
        self.last_time = t
        self.row_coasting_age = coasting_age
        out = []
        for x in phantoms:
            y = _copy(x)
            y.xy = x.predict(t)
            out.append(y)
        return out


def _copy(x: _Track) -> _Track:
    return replace(x, xy=x.xy.copy(), vxy=x.vxy.copy())


class CalibratedVisibilityPlanner(IDMMobilPlanner):
    """IDM + MOBIL on a belief sized from the perception calibration (module docstring, steps 1-5).

    ``env``: the env it drives (its observation's decoding settings, the ego's own state, the map, the
    ``perception_config`` of ``calibrated`` for ``track_memory_s``, ``speed_noise_gain`` and the calibration
    file); other vehicles only through the observation.
    """

    name = "visibility-calibrated"

    def __init__(self, env, params: IDMParams | None = None, calibrated: CalibratedParams | None = None) -> None:
        super().__init__(env, params)
        self.params = calibrated or CalibratedParams()
        unwrapped = env.unwrapped
        vf = getattr(getattr(unwrapped, "observation_type", None), "visibility_feature", "off")
        #: Whether the visibility column carries information (``visibility_feature="on"``); if not, IDM + MOBIL.
        self.informative = vf == "on"
        pcfg = dict(_PERCEPTION_DEFAULTS)
        mode = unwrapped.config.get("perception") if hasattr(unwrapped, "config") else None
        if mode == "calibrated":
            resolved = resolve_perception_config(mode, unwrapped.config.get("perception_config") or {})
            pcfg.update({k: v for k, v in resolved.items() if k in pcfg})
        self.calibration = load_calibration(self.params.calibration or pcfg["calibration"])
        self.track_memory_s = float(self.params.track_memory_s if self.params.track_memory_s is not None
                                    else pcfg["track_memory_s"])
        self.speed_noise_gain = float(self.params.speed_noise_gain if self.params.speed_noise_gain is not None
                                      else pcfg["speed_noise_gain"])
        self.tracker = PhantomTracker(self.params)
        self._obs_settings = None
        #: The belief of the last decision (None before the first, or when the column is not informative).
        self.last_belief: Belief | None = None

    def reset(self) -> None:
        super().reset()
        self.tracker.reset()
        self._obs_settings = None
        self.last_belief = None

    def act(self, obs) -> int:
        if not self.informative:
            return super().act(obs)
        unwrapped = self.env.unwrapped
        if self._obs_settings is None:
            self._obs_settings = kinematics_settings(unwrapped)
        ego = unwrapped.vehicle
        perceived = decode(obs, self._obs_settings, ego.position, ego.velocity)
        if not perceived.has_visibility:
            return super().act(obs)
        dt = 1.0 / float(unwrapped.config.get("policy_frequency", 1))
        self.last_belief = self.belief(perceived, float(unwrapped.time), dt, np.asarray(ego.position, float),
                                       float(ego.heading))
        # IDMMobilPlanner's decision on an already decoded Perceived (asked to be made public as ``decide``)
        action = self.decide(unwrapped, ego, self.last_belief)
        if self.params.cautious_only:
            action = no_bolder(action, self.decide(unwrapped, ego, perceived),
                               dict(unwrapped.action_type.actions_indexes))
        return action

    def belief(self, perceived: Perceived, t: float, dt: float, ego_xy: NDArray, ego_heading: float) -> Belief:
        """The belief (module docstring) from the rows ``perceived`` observed at time ``t`` (policy period ``dt``)."""
        phantoms = self.tracker.update(perceived, t)
        age = self.tracker.row_coasting_age
        xy = np.concatenate([perceived.xy, np.array([x.xy for x in phantoms]).reshape(-1, 2)])
        vxy = np.concatenate([perceived.vxy, np.array([x.vxy for x in phantoms]).reshape(-1, 2)])
        heading = np.concatenate([perceived.heading, [x.heading for x in phantoms]])
        length = np.concatenate([perceived.length, [x.length for x in phantoms]])
        width = np.concatenate([perceived.width, [x.width for x in phantoms]])
        vis = np.concatenate([perceived.visibility, np.zeros(len(phantoms))])
        ph_age = [(t - x.evidence) if np.isfinite(x.evidence) else (self.track_memory_s + t - x.seen)
                  for x in phantoms]
        coast_age = np.concatenate([age, ph_age])
        dist = np.linalg.norm(xy - ego_xy, axis=-1)
        cal = self.calibration
        tau = staleness(vis, dist, cal, dt, self.track_memory_s, coast_age)
        tau[: len(perceived)] = listed_staleness(tau[: len(perceived)], self.track_memory_s)
        m = margins(vis, dist, tau, cal, self.params, dt, self.track_memory_s, self.speed_noise_gain)
        new_v = closing_velocity(xy, vxy, heading, m["speed"], ego_xy, ego_heading)
        return Belief(
            xy=xy, vxy=new_v, heading=heading, length=length + 2.0 * m["lon"], width=width + 2.0 * m["lat"],
            visibility=vis, has_visibility=True, staleness=tau, time_gap_extra=m["time_gap"],
            margin_lon=m["lon"], margin_lat=m["lat"], phantom=np.arange(len(xy)) >= len(perceived),
        )

    def leader_terms(self, perceived: Perceived, lead: int, gap: float) -> tuple[float, float, float, float]:
        """IDM terms behind ``lead``: the time gap grows by the row's ``time_gap_extra`` (the bumper ``gap`` and the
        speed already carry the margins, see :meth:`belief`)."""
        g, vl, tg, s0 = super().leader_terms(perceived, lead, gap)
        if isinstance(perceived, Belief):
            tg = tg + float(perceived.time_gap_extra[lead])
        return g, vl, tg, s0


#: How bold each meta-action is, for :func:`no_bolder` (a lane change keeps the speed).
BOLDNESS = {"SLOWER": 0, "IDLE": 1, "LANE_LEFT": 1, "LANE_RIGHT": 1, "FASTER": 2}


def no_bolder(action: int, reference: int, actions: dict) -> int:
    """``action`` unless it is bolder (faster) than ``reference``; then ``reference`` if that is longitudinal, else
    ``IDLE`` (module docstring, step 6). ``actions``: meta-action name -> index.

    >>> acts = {"LANE_LEFT": 0, "IDLE": 1, "LANE_RIGHT": 2, "FASTER": 3, "SLOWER": 4}
    >>> no_bolder(3, 1, acts), no_bolder(4, 1, acts), no_bolder(3, 0, acts), no_bolder(0, 3, acts)
    (1, 4, 1, 0)
    """
    names = {v: k for k, v in actions.items()}
    a, r = names[int(action)], names[int(reference)]
    if BOLDNESS.get(a, 1) <= BOLDNESS.get(r, 1):
        return int(action)
    return int(reference) if r in ("SLOWER", "IDLE", "FASTER") else int(actions["IDLE"])


def make_calibrated_planner(env, idm: IDMParams | None = None, *, params: IDMParams | None = None,
                            calibrated: CalibratedParams | None = None, **fields_) -> CalibratedVisibilityPlanner:
    """A :class:`CalibratedVisibilityPlanner` for ``env``.

    ``idm`` (or ``params``, the keyword the other rule planners take): :class:`agents.rule_based.IDMParams`;
    ``calibrated``: a whole :class:`CalibratedParams`, or its fields as keywords (over it). An unknown key is a
    ``ValueError`` naming it.
    """
    known = {f.name for f in fields(CalibratedParams)}
    bad = sorted(set(fields_) - known)
    if bad:
        raise ValueError(f"make_calibrated_planner: unknown parameter(s) {bad}; known: {sorted(known)}")
    if idm is not None and params is not None:
        raise ValueError("make_calibrated_planner: give the IDMParams once (idm= or params=), not both")
    base = calibrated or CalibratedParams()
    return CalibratedVisibilityPlanner(env, idm or params, replace(base, **fields_) if fields_ else base)


def _register() -> None:
    """Register ``"visibility-calibrated"`` with :func:`agents.rule_based.make_planner` where it offers
    ``register_planner`` (the hook the study engineer adds); a no-op before."""
    from . import rule_based

    register = getattr(rule_based, "register_planner", None)
    if register is not None and CalibratedVisibilityPlanner.name not in getattr(rule_based, "PLANNERS", {}):
        register(CalibratedVisibilityPlanner.name, make_calibrated_planner)


_register()


__all__ = [
    "BOLDNESS", "Belief", "CalibratedParams", "CalibratedVisibilityPlanner", "LEADER_ANGLE", "PhantomTracker", "closing_velocity",
    "error_sd", "listed_staleness", "make_calibrated_planner", "margins", "no_bolder", "staleness",
]
