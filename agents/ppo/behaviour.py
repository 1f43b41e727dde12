"""What a PPO run learned beyond its clone (issue 30 item 4): behaviour on the same seeds, attention, saliency.

A warm-started run (``PPOConfig.warm_start``) saves the policy cloned from its rule planner as
``checkpoints/ppo_0.zip`` before PPO's first step (:mod:`agents.ppo.run`). :func:`compare_behaviour` drives the
run's trained policy and that clone (or any model of the same observation space) on the same env seeds, in the
run's own env (:func:`agents.ppo.make_train_env`: its arm, perception, reward and frame stack), and records at
every decision the ego's speed, its distance along its route to the first conflict zone, and the action of the
policy that drives -- with the other policy's action on the same input, so the steps where they disagree are
known.

**The conflict zone.** The worst-case-hidden planner's geometry (:func:`agents.phantom.route_conflicts`, public):
at the episode's reset the ego's route (:func:`agents.phantom.route_lanes`) and the lanes that conflict with it
(the ego's footprint within ``HiddenRoadUserParams.conflict_distance`` of their centre line); the zone is the
first of them along the route. The distance is the route arc from the ego's centre to the zone's start, the
ego's lane located on that route (:meth:`agents.rule_based.IDMMobilPlanner.driving_lane`); NaN off the route,
<= 0 once the ego is in or past the zone. At the intersection it starts about 2 m past the stop line.

**Approach classes** (:func:`classify_approach`, thresholds :class:`ApproachThresholds`), from the states before
the first one in the zone:

* ``go`` -- never below ``stop_speed`` before the zone, and no creep;
* ``wait`` -- below ``stop_speed`` at some state before the zone, then in the zone;
* ``creep`` -- never stopped, but at least ``creep_s`` seconds of consecutive states with a speed in
  ``[stop_speed, creep_speed]`` before the zone;
* ``never`` -- the episode ended (timeout, or a crash) before the ego reached the zone;
* ``none`` -- no conflict zone on the ego's route (a scenario without one).

A stop that is followed by a creep counts as ``wait``; each row also has the stopped and the longest creeping
time, so the mix stays visible. The episode's outcome (``crash``, ``arrival``, ``timeout``: ``info["outcome"]``)
is a column of its own.

**Attention** (:func:`attention_weights`, :func:`attention_summary`): the ego-attention layer of the policy
(:class:`agents.ppo.attention.EgoAttentionExtractor`, also inside
:class:`agents.ppo.road_features.RoadAttentionExtractor`) computes its weights with ``need_weights=False``; a
forward pre-hook registered here on its ``nn.MultiheadAttention`` captures the query, keys and padding mask of a
real forward of the policy, and the same module is called again on them with ``need_weights=True``. The weights
(mean over heads) of the ego query over the tokens are summed by row kind: the ego row, the vehicle rows by
distance rank (the Kinematics rows are sorted by distance), by perceived visibility where the arm has the
column, and the padding rows (masked: always 0).

**Saliency** (:func:`road_saliency`, :func:`saliency_summary`): for a road-visibility arm, the gradient of the
chosen action's logit (the actor's raw output, SB3's ``action_net``) with respect to the ``road_visibility``
block, by torch autograd on the SB3 policy as loaded, summed over frames, then aggregated by lane row (the
network's lanes in their own order, ``RoadNetwork.lanes_dict``) and by column
(:data:`envs.observation.ROAD_VISIBILITY_COLUMNS`).

Seeds: by default :data:`BEHAVIOUR_SEED_BASE` + i, a range of its own (:func:`seed_range` names the documented
ranges): not training resets, demonstrations, learning-curve validation or the study's seeds.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..phantom import HiddenRoadUserParams, route_conflicts, route_lanes
from ..rule_based import IDMMobilPlanner
from .config import DEMO_EPISODE_LIMIT, DEMO_SEED_BASE, EVAL_SEED_BASE, TRAIN_SEED_LIMIT, VALIDATION_SEED_BASE

__all__ = [
    "APPROACHES", "BEHAVIOUR_SEED_BASE", "CLONE_CHECKPOINT", "Approach", "ApproachThresholds", "Behaviour",
    "EpisodeTrace", "ZoneTracker", "action_logits", "attention_summary", "attention_weights", "behaviour_seeds",
    "classify_approach", "compare_behaviour", "crosstab", "ego_attention", "env_has_column", "markdown",
    "road_saliency", "rollout", "saliency_summary", "seed_range", "summaries", "to_json", "token_kinds",
    "write_behaviour",
]

#: The approach classes of :func:`classify_approach`, in the order of the tables.
APPROACHES = ("go", "wait", "creep", "never", "none")
#: First env seed of the behaviour comparison: above the learning-curve validation seeds of any run with fewer
#: than 2,000,000 evaluation episodes (5,000,000..), below the study's development (9,000,000..) and test seeds
#: (10,000,000..), clear of training resets (< 1,000,000) and demonstrations (2,000,000..2,999,999).
BEHAVIOUR_SEED_BASE = 7_000_000
#: Where a warm-started run keeps its clone, relative to the run folder (:mod:`agents.ppo.run`).
CLONE_CHECKPOINT = "checkpoints/ppo_0.zip"
#: The study's development seeds (``agents.study.grid.DEV_SEED_BASE``; agents.ppo does not import the study).
_DEV_SEED_BASE = 9_000_000


def behaviour_seeds(n: int, base: int = BEHAVIOUR_SEED_BASE) -> list[int]:
    """The env seeds of a behaviour comparison: ``base + i``, ``i < n``.

    >>> behaviour_seeds(2)
    [7000000, 7000001]
    """
    if isinstance(n, bool) or int(n) != n or n < 1:
        raise ValueError(f"episodes must be an integer >= 1, got {n!r}")
    if isinstance(base, bool) or int(base) != base or base < 0:
        raise ValueError(f"seed base must be an integer >= 0, got {base!r}")
    return [int(base) + i for i in range(int(n))]


def seed_range(seed: int) -> str:
    """The documented range an env seed lies in (docs/ppo.md, docs/study.md): ``"training"`` (resets
    ``seed * 1000 + rank``), ``"demonstrations"``, ``"validation"`` (learning curves, ``best.zip``'s pick),
    ``"behaviour"`` (:data:`BEHAVIOUR_SEED_BASE`), ``"study development"``, ``"study test"``, or ``"other"``.

    >>> seed_range(7_000_003), seed_range(5_000_000), seed_range(10_000_000), seed_range(3)
    ('behaviour', 'validation', 'study test', 'training')
    """
    s = int(seed)
    if 0 <= s < TRAIN_SEED_LIMIT * 1000:
        return "training"
    if DEMO_SEED_BASE <= s < DEMO_SEED_BASE + TRAIN_SEED_LIMIT * DEMO_EPISODE_LIMIT:
        return "demonstrations"
    if VALIDATION_SEED_BASE <= s < BEHAVIOUR_SEED_BASE:
        return "validation"
    if BEHAVIOUR_SEED_BASE <= s < _DEV_SEED_BASE:
        return "behaviour"
    if _DEV_SEED_BASE <= s < EVAL_SEED_BASE:
        return "study development"
    if s >= EVAL_SEED_BASE:
        return "study test"
    return "other"


# ------------------------------------------------------------------------------------------ the classifier
@dataclass(frozen=True)
class ApproachThresholds:
    """The thresholds of :func:`classify_approach` (m/s, s).

    ``stop_speed`` 0.5 m/s: the junction's lowest meta-action target is 0 and its slowest moving one 4.5 m/s
    (``envs.JUNCTION_TARGET_SPEEDS``), so a stopped ego settles well below it. ``creep_speed`` 5 m/s: just above
    that 4.5 m/s creep target (the worst-case-hidden planner's ``creep_speed``), below the 9 m/s cruise.
    ``creep_s`` 3 s: longer than the ego's braking from 9 m/s to a stop passes through the creep band (about
    1-2 s at highway-env's braking), so a stop's deceleration alone is not a creep.
    """

    stop_speed: float = 0.5
    creep_speed: float = 5.0
    creep_s: float = 3.0

    def __post_init__(self) -> None:
        for name in ("stop_speed", "creep_speed", "creep_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"ApproachThresholds.{name} must be a number > 0, got {v!r}")
        if self.creep_speed <= self.stop_speed:
            raise ValueError(f"ApproachThresholds.creep_speed ({self.creep_speed!r}) must be above stop_speed "
                             f"({self.stop_speed!r})")


@dataclass(frozen=True)
class Approach:
    """One episode's approach: ``kind`` in :data:`APPROACHES`; ``entry`` the index of the first state in the zone
    (None if never); ``stopped_s`` the time spent below the stop speed before the zone; ``creep_s`` the longest
    creeping stretch before it (both: states x policy period)."""

    kind: str
    entry: int | None
    stopped_s: float
    creep_s: float


def _longest_run(flags: np.ndarray) -> int:
    best = cur = 0
    for f in flags:
        cur = cur + 1 if f else 0
        best = max(best, cur)
    return best


def classify_approach(speed: Sequence[float], distance: Sequence[float], dt: float,
                      thresholds: ApproachThresholds = ApproachThresholds()) -> Approach:
    """The approach class of one episode's states (module docstring).

    Parameters
    ----------
    speed : sequence of float
        The ego's speed [m/s] at each state (each decision, then the final state).
    distance : sequence of float
        Its route distance [m] to the conflict zone at the same states (NaN: unknown, off the route); the first
        state with a distance <= 0 is the entry.
    dt : float
        The policy period [s]: each state before the zone stands for one period.
    thresholds : ApproachThresholds

    Examples
    --------
    >>> classify_approach([9, 9, 9, 9], [20, 11, 2, -7], 1.0).kind
    'go'
    >>> classify_approach([9, 4, 0.2, 0.1, 4, 9], [30, 22, 19, 19, 15, -1], 1.0)
    Approach(kind='wait', entry=5, stopped_s=2.0, creep_s=1.0)
    >>> classify_approach([4.5, 4.5, 4.5, 4.5, 9], [20, 16, 11, 7, -2], 1.0).kind
    'creep'
    >>> classify_approach([9, 0, 0, 0], [20, 12, 12, 12], 1.0).kind
    'never'
    >>> classify_approach([9, 9], [float("nan"), float("nan")], 1.0).kind
    'none'
    """
    v = np.asarray(speed, dtype=float)
    d = np.asarray(distance, dtype=float)
    if v.ndim != 1 or d.shape != v.shape or v.size == 0:
        raise ValueError(f"classify_approach: speed and distance must be 1-d of one length >= 1, got shapes "
                         f"{v.shape} and {d.shape}")
    if not np.isfinite(v).all():
        raise ValueError(f"classify_approach: speed must be finite, got {float(v[~np.isfinite(v)][0])!r} at state "
                         f"{int(np.flatnonzero(~np.isfinite(v))[0])}")
    if not (isinstance(dt, int | float) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"classify_approach: dt must be a number > 0, got {dt!r}")
    t = thresholds
    inside = np.flatnonzero(d <= 0)  # NaN compares False: unknown is not inside
    entry = int(inside[0]) if inside.size else None
    before = v[:entry] if entry is not None else v
    stopped = before < t.stop_speed
    creeping = (before >= t.stop_speed) & (before <= t.creep_speed)
    stopped_s = float(stopped.sum() * dt)
    creep_s = float(_longest_run(creeping) * dt)
    if not np.isfinite(d).any():
        kind = "none"
    elif entry is None:
        kind = "never"
    elif stopped.any():
        kind = "wait"
    elif creep_s >= t.creep_s - 1e-9:  # n states x dt against a threshold in seconds: no float-rounding miss
        kind = "creep"
    else:
        kind = "go"
    return Approach(kind, entry, stopped_s, creep_s)


def crosstab(rows: Sequence[dict], a: str = "clone", b: str = "ppo",
             kinds: Sequence[str] = APPROACHES) -> dict[str, dict[str, int]]:
    """Counts of ``(row[a], row[b])``: ``{a_kind: {b_kind: count}}`` over ``kinds`` (every pair present, zeros
    included); a value outside ``kinds`` is a ``ValueError`` naming the row.

    >>> crosstab([{"clone": "go", "ppo": "wait"}, {"clone": "go", "ppo": "wait"}, {"clone": "wait", "ppo": "wait"}],
    ...          kinds=("go", "wait"))
    {'go': {'go': 0, 'wait': 2}, 'wait': {'go': 0, 'wait': 1}}
    """
    table = {x: {y: 0 for y in kinds} for x in kinds}
    for i, r in enumerate(rows):
        x, y = r.get(a), r.get(b)
        if x not in table or y not in table:
            raise ValueError(f"crosstab: row {i} has {a}={x!r}, {b}={y!r}; expected values in {list(kinds)}")
        table[x][y] += 1
    return table


# ------------------------------------------------------------------------------------------ the zone
class ZoneTracker:
    """The ego's route distance to the first conflict zone of its route, fixed at the episode's reset
    (module docstring). ``ZoneTracker(env.unwrapped)`` right after ``reset``; ``distance()`` at each state."""

    def __init__(self, unwrapped, hidden: HiddenRoadUserParams | None = None, length: float = 1000.0,
                 depth: int = 8) -> None:
        self.u = unwrapped
        h = hidden or HiddenRoadUserParams()
        ego = unwrapped.vehicle
        route = route_lanes(unwrapped, ego, IDMMobilPlanner.driving_lane(ego), length, depth=depth)
        self.offsets = {tuple(li): (lane, off) for li, lane, off in route}
        conflicts = route_conflicts(unwrapped.road.network, route, h.conflict_distance, (ego.LENGTH, ego.WIDTH))
        self.zone_in = min((c.route_in for c in conflicts), default=None)
        self.zone_lane = min(conflicts, key=lambda c: c.route_in).lane_index if conflicts else None

    def distance(self) -> float:
        """Route arc [m] from the ego's centre to the zone's start now: NaN where the route has no zone or the ego
        is on no lane of it."""
        if self.zone_in is None:
            return math.nan
        ego = self.u.vehicle
        for li in (IDMMobilPlanner.driving_lane(ego), ego.lane_index):
            hit = self.offsets.get(tuple(li))
            if hit is not None:
                lane, off = hit
                return float(self.zone_in - (off + float(lane.local_coordinates(ego.position)[0])))
        return math.nan


# ------------------------------------------------------------------------------------------ rollouts
@dataclass
class EpisodeTrace:
    """One episode: per state (each decision, then the final state) ``speed`` [m/s] and ``distance`` [m] to the
    zone; per decision ``actions`` (the driving policy's) and ``other_actions`` (the other policy's on the same
    input, or None), ``inputs`` (the model inputs, where kept); ``outcome`` (``info["outcome"]``), ``dt`` [s]."""

    policy: str
    seed: int
    speed: list[float]
    distance: list[float]
    actions: list[int]
    other_actions: list[int] | None
    outcome: str
    dt: float
    inputs: list = field(default_factory=list, repr=False)

    def approach(self, thresholds: ApproachThresholds = ApproachThresholds()) -> Approach:
        return classify_approach(self.speed, self.distance, self.dt, thresholds)

    @property
    def disagreements(self) -> list[int]:
        """The decisions at which the other policy would have chosen another action."""
        if self.other_actions is None:
            return []
        return [i for i, (a, b) in enumerate(zip(self.actions, self.other_actions)) if a != b]


def _act(model, obs) -> int:
    action, _ = model.predict(obs, deterministic=True)
    return int(action)


def rollout(model, env, seed: int, name: str = "policy", other=None, keep_inputs: bool = False) -> EpisodeTrace:
    """Drive one episode of ``env`` (a run's training env, ``make_train_env(cfg, monitor=False)``: its
    observation is the model input) from ``seed`` with the SB3 ``model``, deterministic; ``other``: a second
    model asked for its action at every decision (it does not drive)."""
    obs, info = env.reset(seed=int(seed))
    u = env.unwrapped
    zone = ZoneTracker(u)
    dt = 1.0 / float(u.config["policy_frequency"])
    speed, dist, actions, others, inputs = [], [], [], [] if other is not None else None, []
    done = False
    while not done:
        speed.append(float(u.vehicle.speed))
        dist.append(zone.distance())
        a = _act(model, obs)
        actions.append(a)
        if other is not None:
            others.append(_act(other, obs))
        if keep_inputs:
            inputs.append(obs)
        obs, _, terminated, truncated, info = env.step(a)
        done = bool(terminated or truncated)
    speed.append(float(u.vehicle.speed))
    dist.append(zone.distance())
    return EpisodeTrace(name, int(seed), speed, dist, actions, others, str(info.get("outcome")), dt, inputs)


@dataclass
class Behaviour:
    """The result of :func:`compare_behaviour`: one row per seed (:meth:`rows`), the traces of both policies,
    the models compared, the lane names of the road block and the Kinematics column names."""

    run_dir: Path
    models: dict[str, str]
    thresholds: ApproachThresholds
    ppo: list[EpisodeTrace]
    clone: list[EpisodeTrace]
    lane_names: list[str]
    kinematics_columns: list[str]
    ppo_model: object = field(repr=False, default=None)
    clone_model: object = field(repr=False, default=None)

    def rows(self) -> list[dict]:
        """Per seed: both approaches and outcomes, entries, stopped and creeping times, steps, disagreements."""
        out = []
        for p, c in zip(self.ppo, self.clone):
            ap, ac = p.approach(self.thresholds), c.approach(self.thresholds)
            out.append({
                "seed": p.seed, "seed_range": seed_range(p.seed),
                "clone": ac.kind, "ppo": ap.kind, "clone_outcome": c.outcome, "ppo_outcome": p.outcome,
                "clone_entry_step": ac.entry, "ppo_entry_step": ap.entry,
                "clone_stopped_s": ac.stopped_s, "ppo_stopped_s": ap.stopped_s,
                "clone_creep_s": ac.creep_s, "ppo_creep_s": ap.creep_s,
                "clone_steps": len(c.actions), "ppo_steps": len(p.actions),
                "ppo_disagreements": len(p.disagreements), "clone_disagreements": len(c.disagreements),
            })
        return out

    def crosstab(self) -> dict[str, dict[str, int]]:
        return crosstab(self.rows())

    def decision_inputs(self, selection: str) -> list:
        """The model inputs of PPO's own episodes at the decision steps: ``"disagree"`` (the clone would act
        otherwise) or ``"before-zone"`` (the last decision before the zone, in episodes that reach it)."""
        out = []
        for t in self.ppo:
            if not t.inputs:  # a trace recorded without them
                continue
            if selection == "disagree":
                out += [t.inputs[i] for i in t.disagreements]
            elif selection == "before-zone":
                e = t.approach(self.thresholds).entry
                if e is not None and 1 <= e <= len(t.inputs):
                    out.append(t.inputs[e - 1])
            else:
                raise ValueError(f"selection must be 'disagree' or 'before-zone', got {selection!r}")
        return out


def _load(run_dir: Path, path: Path):
    from .run import PPORun

    return PPORun.load(run_dir, checkpoint=path).model


def compare_behaviour(run_dir: str | os.PathLike, seeds: Sequence[int], *, clone: str | os.PathLike | None = None,
                      model: str = "auto", thresholds: ApproachThresholds = ApproachThresholds()) -> Behaviour:
    """Drive a run's policy and its clone on ``seeds`` in the run's own env (module docstring).

    ``model``: ``"best"`` (``best.zip``, checked against the curve), ``"final"`` (``model.zip``) or ``"auto"``
    (``best.zip`` where the run has one). ``clone``: a model file of the same observation space; default the
    run's :data:`CLONE_CHECKPOINT`. A missing file is a one-line ``ValueError`` naming it.
    """
    from .run import BEST_MODEL, PPORun
    from .train_env import make_train_env

    run_dir = Path(run_dir)
    if model not in ("auto", "best", "final"):
        raise ValueError(f"model must be 'auto', 'best' or 'final', got {model!r}")
    best = model == "best" or (model == "auto" and (run_dir / BEST_MODEL).exists())
    run = PPORun.load(run_dir, best=best)
    clone_path = Path(clone) if clone is not None else run_dir / CLONE_CHECKPOINT
    if not clone_path.is_file():
        why = ("the run was not warm-started (warm_start is None): pass a clone model"
               if run.config.warm_start is None and clone is None else
               "a run warm-started at 185f40b or later keeps it in the folder it trained in; pass --clone")
        raise ValueError(f"{clone_path}: no such clone model ({why})")
    clone_model = _load(run_dir, clone_path)
    env = make_train_env(run.config, monitor=False)
    try:
        for name, m in (("the clone", clone_model), ("the run's model", run.model)):
            if m.observation_space != env.observation_space:
                raise ValueError(f"{clone_path if name == 'the clone' else run_dir}: {name} takes "
                                 f"{m.observation_space}, the run's env gives {env.observation_space}")
        ppo, cl = [], []
        for s in seeds:
            ppo.append(rollout(run.model, env, s, "ppo", other=clone_model, keep_inputs=True))
            cl.append(rollout(clone_model, env, s, "clone", other=run.model))
        u = env.unwrapped
        lanes = [f"{a}->{b}:{i}" for a, b, i in u.road.network.lanes_dict()]
        columns = list(u.observation_type.features)
        if env_has_column(run.config):
            columns.append("visibility")
    finally:
        env.close()
    return Behaviour(run_dir, {"ppo": str(run_dir / (BEST_MODEL if best else "model.zip")),
                               "clone": str(clone_path)}, thresholds, ppo, cl, lanes, columns,
                     ppo_model=run.model, clone_model=clone_model)


def env_has_column(config) -> bool:
    """Whether a run's Kinematics rows end with the visibility column (its arm's ``visibility_feature``)."""
    import envs

    from ..arm_env import env_config

    cfg = env_config(config.env_id, config.visibility, config.perception, config.env_extra)
    return envs.visibility_column(cfg.get("visibility_feature", "off")) != "off"


# ------------------------------------------------------------------------------------------ attention
def ego_attention(policy):
    """The :class:`agents.ppo.attention.EgoAttentionExtractor` of an SB3 policy's actor (inside a
    :class:`agents.ppo.road_features.RoadAttentionExtractor` for a road arm); ``ValueError`` for a policy
    without one (``policy="mlp"``)."""
    from .attention import EgoAttentionExtractor
    from .road_features import RoadAttentionExtractor

    ext = policy.pi_features_extractor
    if isinstance(ext, RoadAttentionExtractor):
        ext = ext.attention
    if not isinstance(ext, EgoAttentionExtractor):
        raise ValueError(f"the policy's features extractor is {type(policy.pi_features_extractor).__name__}, "
                         "not ego-attention: no attention weights (policy='ego-attention' has them)")
    return ext


def _batched(policy, inputs: Sequence):
    """A batch of model inputs as the policy's tensors (SB3's ``obs_to_tensor``)."""
    from .road_features import stack_observations

    obs, _ = policy.obs_to_tensor(stack_observations(list(inputs)))
    return obs


def attention_weights(policy, inputs: Sequence) -> tuple[np.ndarray, np.ndarray]:
    """The ego query's attention weights over the tokens, mean over heads, for a batch of model inputs:
    ``(weights (B, frames * rows), padding (B, frames * rows) bool)``; each row of weights sums to 1, padding
    tokens have weight 0. Tokens are frame-major: token ``f * rows + r`` is row ``r`` of frame ``f``."""
    import torch
    from stable_baselines3.common.preprocessing import preprocess_obs

    att = ego_attention(policy)
    seen: dict = {}

    def capture(module, args, kwargs):
        seen["args"], seen["kwargs"] = args, kwargs

    handle = att.attention.register_forward_pre_hook(capture, with_kwargs=True)
    try:
        with torch.no_grad():
            obs = _batched(policy, inputs)
            policy.pi_features_extractor(preprocess_obs(obs, policy.observation_space, policy.normalize_images))
    finally:
        handle.remove()
    query, key, value = seen["args"]
    mask = seen["kwargs"]["key_padding_mask"]
    with torch.no_grad():
        _, w = att.attention(query, key, value, key_padding_mask=mask, need_weights=True,
                             average_attn_weights=True)
    return w[:, 0].numpy().astype(np.float64), mask.numpy().astype(bool)


def token_kinds(kinematics: np.ndarray, padding: np.ndarray, has_visibility: bool, ranks: int = 3,
                visible_at: float = 0.5) -> list[list[str]]:
    """The row kind of each token of a batch: ``"ego"``, ``"padding"`` or ``"vehicle rank k"`` (``k`` > ``ranks``
    pooled as ``"vehicle rank >k"``), with ``" | visibility < x"`` / ``" | visibility >= x"`` added where the rows
    have the visibility column (``visible_at``: x). ``kinematics``: ``(B, frames, rows, columns)``.

    >>> kin = np.zeros((1, 1, 3, 2)); kin[0, 0, :2] = [[1, 1], [1, 0.2]]
    >>> token_kinds(kin, np.array([[False, False, True]]), has_visibility=True)
    [['ego', 'vehicle rank 1 | visibility < 0.5', 'padding']]
    """
    b, frames, rows, _ = kinematics.shape
    out = []
    for i in range(b):
        kinds = []
        for f in range(frames):
            for r in range(rows):
                if padding[i, f * rows + r]:
                    kinds.append("padding")
                    continue
                if r == 0:
                    kinds.append("ego")
                    continue
                k = f"vehicle rank {r}" if r <= ranks else f"vehicle rank >{ranks}"
                if has_visibility:
                    v = float(kinematics[i, f, r, -1])
                    k += f" | visibility {'<' if v < visible_at else '>='} {visible_at:g}"
                kinds.append(k)
        out.append(kinds)
    return out


def _kinematics(inputs: Sequence) -> np.ndarray:
    from .road_features import KINEMATICS_KEY

    return np.stack([np.asarray(x[KINEMATICS_KEY] if isinstance(x, dict) else x, dtype=np.float64)
                     for x in inputs])


def attention_summary(policy, inputs: Sequence, has_visibility: bool, ranks: int = 3) -> dict:
    """The ego query's attention at ``inputs`` (decision steps), summed by row kind (:func:`token_kinds`) per
    step, then averaged over the steps (a kind absent at a step counts 0 there): ``{"steps": n, "mean": {kind:
    share}, "present": {kind: steps with it}}``; the shares sum to 1. With ``has_visibility``, also
    ``"by_visibility"``: the vehicles' shares pooled over ranks."""
    if not inputs:
        return {"steps": 0, "mean": {}, "present": {}}
    w, pad = attention_weights(policy, inputs)
    kinds = token_kinds(_kinematics(inputs), pad, has_visibility, ranks)
    sums: dict[str, float] = {}
    present: dict[str, int] = {}
    for i, ks in enumerate(kinds):
        step: dict[str, float] = {}
        for k, x in zip(ks, w[i]):
            step[k] = step.get(k, 0.0) + float(x)
        for k, x in step.items():
            sums[k] = sums.get(k, 0.0) + x
            present[k] = present.get(k, 0) + 1
    n = len(kinds)
    out = {"steps": n, "mean": {k: sums[k] / n for k in sorted(sums, key=_kind_order)},
           "present": {k: present[k] for k in sorted(present, key=_kind_order)}}
    if has_visibility:
        vis: dict[str, float] = {}
        for k, x in out["mean"].items():
            if " | " in k:
                key = k.split(" | ", 1)[1]
                vis[key] = vis.get(key, 0.0) + x
        out["by_visibility"] = dict(sorted(vis.items()))
    return out


def _kind_order(k: str) -> tuple:
    if k == "ego":
        return (0, 0, k)
    if k == "padding":
        return (2, 0, k)
    rank = k.split(" | ")[0].removeprefix("vehicle rank ")
    return (1, int(rank.lstrip(">")) + (0.5 if rank.startswith(">") else 0), k)


# ------------------------------------------------------------------------------------------ saliency
def action_logits(policy, obs):
    """The actor's raw action logits (SB3's ``action_net`` on the actor's latent) for a batch of policy tensors
    ``obs`` (``policy.obs_to_tensor``), differentiable: the deterministic action is their argmax."""
    from stable_baselines3.common.preprocessing import preprocess_obs

    features = policy.pi_features_extractor(preprocess_obs(obs, policy.observation_space, policy.normalize_images))
    return policy.action_net(policy.mlp_extractor.forward_actor(features))


def road_saliency(policy, inputs: Sequence) -> tuple[np.ndarray, np.ndarray]:
    """The gradient of the chosen (argmax) action's logit with respect to the ``road_visibility`` block, for a
    batch of model inputs of a road-visibility arm: ``(actions (B,), gradients (B, frames, lanes, columns))``."""
    import torch

    from .road_features import ROAD_KEY

    obs = _batched(policy, inputs)
    if not isinstance(obs, dict) or ROAD_KEY not in obs:
        raise ValueError(f"road saliency needs a road-visibility arm's Dict observation with {ROAD_KEY!r}; the "
                         f"policy takes {policy.observation_space}")
    road = obs[ROAD_KEY].detach().clone().requires_grad_(True)
    logits = action_logits(policy, {**obs, ROAD_KEY: road})
    actions = logits.argmax(dim=1)
    chosen = logits.gather(1, actions[:, None]).sum()  # the rows are independent: one backward for the batch
    (grad,) = torch.autograd.grad(chosen, road)
    return actions.numpy(), grad.numpy().astype(np.float64)


def saliency_summary(policy, inputs: Sequence, lane_names: Sequence[str], top: int = 5) -> dict:
    """Mean absolute saliency (:func:`road_saliency`, summed over frames) at ``inputs``: by lane row (the ``top``
    largest, with their names; rows past the network's lanes are ``"(no lane k)"``), by column
    (:data:`envs.observation.ROAD_VISIBILITY_COLUMNS`), and the full ``(lanes, columns)`` table."""
    from envs.observation import ROAD_VISIBILITY_COLUMNS

    if not inputs:
        return {"steps": 0}
    _, g = road_saliency(policy, inputs)
    table = np.abs(g.sum(axis=1)).mean(axis=0)  # (lanes, columns)
    names = [lane_names[k] if k < len(lane_names) else f"(no lane {k})" for k in range(table.shape[0])]
    by_lane = table.sum(axis=1)
    order = np.argsort(-by_lane, kind="stable")[:top]
    return {"steps": len(inputs),
            "by_column": {c: float(x) for c, x in zip(ROAD_VISIBILITY_COLUMNS, table.sum(axis=0))},
            "top_lanes": [{"lane": names[k], "row": int(k), "saliency": float(by_lane[k]),
                           **{c: float(table[k, j]) for j, c in enumerate(ROAD_VISIBILITY_COLUMNS)}}
                          for k in order],
            "table": table.tolist(), "lanes": names}


def summaries(b: Behaviour) -> dict:
    """Attention (PPO's and the clone's policy on the same inputs) and, for a road arm, saliency, at each
    selection of decision steps (:meth:`Behaviour.decision_inputs`)."""
    from .road_features import ROAD_KEY

    has_vis = "visibility" in b.kinematics_columns
    out: dict = {}
    for sel in ("disagree", "before-zone"):
        inputs = b.decision_inputs(sel)
        part: dict = {"steps": len(inputs)}
        out[sel] = part
        if not inputs:
            continue
        for name, m in (("ppo", b.ppo_model), ("clone", b.clone_model)):
            try:
                part[f"attention_{name}"] = attention_summary(m.policy, inputs, has_vis)
            except ValueError as e:  # an MLP policy: no attention
                part[f"attention_{name}"] = {"error": str(e)}
            if isinstance(inputs[0], dict) and ROAD_KEY in inputs[0]:
                part[f"saliency_{name}"] = saliency_summary(m.policy, inputs, b.lane_names)
    return out


def to_json(b: Behaviour) -> dict:
    """Everything of a comparison but the models and inputs, as plain JSON."""
    return {"run": str(b.run_dir), "models": b.models, "thresholds": asdict(b.thresholds),
            "seeds": [t.seed for t in b.ppo], "rows": b.rows(), "crosstab": b.crosstab(),
            "summaries": summaries(b)}


# ------------------------------------------------------------------------------------------ outputs
#: Columns of ``episodes.csv`` (one row per seed, :meth:`Behaviour.rows`).
EPISODE_COLUMNS = (
    "seed", "seed_range", "clone", "ppo", "clone_outcome", "ppo_outcome", "clone_entry_step", "ppo_entry_step",
    "clone_stopped_s", "ppo_stopped_s", "clone_creep_s", "ppo_creep_s", "clone_steps", "ppo_steps",
    "ppo_disagreements", "clone_disagreements",
)
#: Columns of ``steps.csv`` (one row per state of every episode; the final state has no action).
STEP_COLUMNS = ("policy", "seed", "state", "speed", "zone_distance", "action", "other_action")


def _csv(columns: Sequence[str], rows: Sequence[dict]) -> str:
    import csv
    import io

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(columns), lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r.get(k) is None else r[k]) for k in columns})
    return buf.getvalue()


def _step_rows(b: Behaviour) -> list[dict]:
    rows = []
    for t in (*b.ppo, *b.clone):
        for i, (v, d) in enumerate(zip(t.speed, t.distance)):
            rows.append({"policy": t.policy, "seed": t.seed, "state": i, "speed": round(v, 4),
                         "zone_distance": None if math.isnan(d) else round(d, 4),
                         "action": t.actions[i] if i < len(t.actions) else None,
                         "other_action": (t.other_actions[i] if t.other_actions is not None
                                          and i < len(t.other_actions) else None)})
    return rows


def _fmt(x, digits: int = 3) -> str:
    return "-" if x is None else (f"{x:.{digits}f}" if isinstance(x, float) else str(x))


def markdown(result: dict) -> str:
    """The tables of a comparison (:func:`to_json`'s dict) as markdown: per seed, the cross-tab clone x PPO,
    attention by row kind and road saliency by column and lane at each selection of decision steps."""
    rows, tab, th = result["rows"], result["crosstab"], result["thresholds"]
    seeds = result["seeds"]
    lines = [f"Run `{result['run']}`: PPO `{Path(result['models']['ppo']).name}` against the clone "
             f"`{result['models']['clone']}`, {len(seeds)} seeds"
             + (f" {seeds[0]}-{seeds[-1]}" if seeds else "")
             + f"; stop below {th['stop_speed']:g} m/s, creep at {th['stop_speed']:g}-{th['creep_speed']:g} m/s "
               f"for >= {th['creep_s']:g} s.", "",
             "| seed | clone | PPO | clone outcome | PPO outcome | clone entry step | PPO entry step | "
             "PPO decisions where the clone differs |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['seed']} | {r['clone']} | {r['ppo']} | {r['clone_outcome']} | {r['ppo_outcome']} | "
                     f"{_fmt(r['clone_entry_step'])} | {_fmt(r['ppo_entry_step'])} | "
                     f"{r['ppo_disagreements']} / {r['ppo_steps']} |")
    # the kinds either policy shows (behaviour.json keeps the full table)
    kinds = [k for k in tab if sum(tab[k].values()) or sum(tab[a][k] for a in tab)] or list(tab)
    lines += ["", "| clone (rows) x PPO (columns) | " + " | ".join(kinds) + " | all |", "|---" * (len(kinds) + 2) + "|"]
    for a in kinds:
        lines.append(f"| {a} | " + " | ".join(str(tab[a][b]) for b in kinds) + f" | {sum(tab[a].values())} |")
    lines.append("| all | " + " | ".join(str(sum(tab[a][b] for a in kinds)) for b in kinds) + f" | {len(rows)} |")
    summ = result.get("summaries", {})
    cols = [(sel, who) for sel in summ for who in ("ppo", "clone")
            if "mean" in summ[sel].get(f"attention_{who}", {})]
    if cols:
        names: list[str] = []
        for sel, who in cols:
            names += [k for k in summ[sel][f"attention_{who}"]["mean"] if k not in names]
        names.sort(key=_kind_order)
        header = " | ".join(f"{who}, {sel} ({summ[sel]['steps']} steps)" for sel, who in cols)
        lines += ["", f"| attention of the ego query, mean share per step | {header} |",
                  "|---" * (len(cols) + 1) + "|"]
        for k in names:
            lines.append(f"| {k} | " + " | ".join(_fmt(summ[sel][f"attention_{who}"]["mean"].get(k, 0.0))
                                                   for sel, who in cols) + " |")
    sal = [(sel, who) for sel in summ for who in ("ppo", "clone") if summ[sel].get(f"saliency_{who}", {}).get("steps")]
    if sal:
        columns = list(summ[sal[0][0]][f"saliency_{sal[0][1]}"]["by_column"])
        lines += ["", "| road saliency, mean abs gradient of the chosen logit | " + " | ".join(columns)
                  + " | top lanes |", "|---" * (len(columns) + 2) + "|"]
        for sel, who in sal:
            s = summ[sel][f"saliency_{who}"]
            top = ", ".join(f"{t['lane']} {t['saliency']:.3g}" for t in s["top_lanes"][:3])
            lines.append(f"| {who}, {sel} ({s['steps']} steps) | "
                         + " | ".join(f"{s['by_column'][c]:.3g}" for c in columns) + f" | {top} |")
    return "\n".join(lines) + "\n"


def write_behaviour(b: Behaviour, out: str | os.PathLike) -> dict[str, Path]:
    """Write a comparison into the folder ``out`` (atomically, file by file): ``episodes.csv`` (per seed),
    ``steps.csv`` (per state), ``behaviour.json`` (:func:`to_json`) and ``behaviour.md`` (:func:`markdown`).
    The caller checks the folder (``simvis.outputs.refuse_non_empty``)."""
    from simvis.io import write_atomic, write_json_atomic

    out = Path(out)
    result = to_json(b)
    text = markdown(result)
    episodes = _csv(EPISODE_COLUMNS, result["rows"])
    steps = _csv(STEP_COLUMNS, _step_rows(b))
    return {"episodes": write_atomic(out / "episodes.csv", lambda f: f.write(episodes)),
            "steps": write_atomic(out / "steps.csv", lambda f: f.write(steps)),
            "json": write_json_atomic(out / "behaviour.json", result),
            "markdown": write_atomic(out / "behaviour.md", lambda f: f.write(text))}
