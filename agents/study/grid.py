"""The study's grid: arms, their comparisons, the jobs that evaluate them, and the checks on what a user asks for.

An *arm* is (scenario, planner, visibility, perception, planner parameters); a PPO arm holds one trained run per
training seed. Every arm of a scenario is evaluated on the same evaluation seeds ``EVAL_SEED_BASE + i``
(disjoint from all training seeds), which makes the comparisons paired.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from functools import cache

import envs
from agents.arm_env import ROAD_VISIBILITY_ARMS, env_config, has_junction  # has_junction: idm-creep's
from agents.ppo import EVAL_SEED_BASE

#: Development seeds: regression checks of a planner change (does it change any episode?) run on seeds
#: ``DEV_SEED_BASE + i``, below the evaluation seeds and above the tuning (2,000,000..) and learning-curve
#: (5,000,000..) seeds, so that no check looks at the episodes the study reports. (Before study v3 the cut-out
#: regression check used evaluation seeds 10,000,000-10,000,019; docs/study.md says so.)
DEV_SEED_BASE = 9_000_000

#: The study's own planners (their arms and comparisons are spelled out below). Any other planner registered with
#: :func:`agents.rule_based.register_planner` is a study planner too (:func:`known_planners`): it gets one arm per
#: perception and its comparisons against :data:`BASELINES`.
PLANNER_NAMES = ("idm-mobil", "idm-creep", "visibility-rule", "visibility-shadow-only", "visibility-column-only",
                 "visibility-calibrated", "ppo", "ppo-guard", "ppo-attn")
#: The baselines a registered planner is compared with, under the same perception (arm family without it).
BASELINES = (("idm-mobil|vis=off", "IDM+MOBIL"), ("idm-creep|vis=off", "IDM+creep"),
             ("visibility-calibrated|vis=on", "the calibrated margins"))
#: Learned planners, each arm one trained run per training seed: ``ppo`` in the bare env; ``ppo-guard`` runs
#: trained behind the lane-change guard (``PPOConfig.lane_change_guard``), evaluated behind the same guard
#: (``agents.lane_change_guard.GuardedPolicy``): PPO plus MOBIL's safety test on its lane changes; ``ppo-attn``
#: an ego-attention policy over the vehicle rows (``PPOConfig.policy``, ``agents.ppo.attention``) in the bare env.
PPO_PLANNERS = ("ppo", "ppo-guard", "ppo-attn")
#: The policy input layer (``PPOConfig.policy``) of each learned planner's runs.
PPO_PLANNER_POLICY = {"ppo": "mlp", "ppo-guard": "mlp", "ppo-attn": "ego-attention"}
#: Which model of a PPO run an arm evaluates: its final ``model.zip`` or its ``best.zip`` (agents.ppo.BEST_MODEL).
PPO_MODELS = ("final", "best")
#: Rule planners that read the visibility column (visibility on, constant or shuffled).
VISIBILITY_PLANNERS = ("visibility-rule", "visibility-shadow-only", "visibility-column-only", "visibility-calibrated")
#: The observation's visibility column per arm: off, on, constant (all 1), shuffled (on, permuted among the
#: listed rows before the planner sees it: same values, no link to the objects).
VISIBILITY_ARMS = ("off", "on", "constant", "shuffled")
#: The learned planners' arms with road visibility in the observation (``agents.arm_env.ROAD_VISIBILITY_ARMS``:
#: ``road``, ``both``, ``road-constant``), built as in training (:func:`agents.arm_env.env_config`). PPO arms
#: only: their observation is a Dict ``{"kinematics", "road_visibility"}``, which a rule planner does not read (the
#: worst-case-hidden planner reads the map from the env itself).
PPO_ROAD_ARMS = tuple(ROAD_VISIBILITY_ARMS)
#: The study's scenarios: the occlusion scenarios of envs v2 and the intersection, where what decides the outcome
#: can be hidden, then highway-fast and merge as controls where occlusion should change nothing.
SCENARIOS = (
    "simvis/cutout-v0", "simvis/occluded-merge-v0", "simvis/left-turn-v0", "simvis/intersection-v0",
    "simvis/highway-fast-v0", "simvis/merge-v0",
)

#: Study-wide env config per scenario, merged over each arm's config (PPO runs must have been trained with it).
#: Horizons: chosen so that at most 10 % of IDM+MOBIL oracle episodes time out (docs/study.md "Horizons"
#: has the measurement and its figures). Controls: highway-env's Kinematics default see_behind=False would hide
#: every follower from MOBIL; configure() replaces the whole "observation" dict, so the entry is the envs' default
#: ({"type": "Kinematics"}) plus it.
SCENARIO_CONFIG: dict[str, dict] = {
    "simvis/intersection-v0": {"duration": 40},
    "simvis/intersection-fast-v0": {"duration": 40},  # the same junction at 5 Hz: the same horizon
    "simvis/left-turn-v0": {"duration": 30},
    "simvis/occluded-merge-v0": {"duration": 30},
    "simvis/highway-fast-v0": {"observation": {"type": "Kinematics", "see_behind": True}},
    "simvis/merge-v0": {"observation": {"type": "Kinematics", "see_behind": True}},
}

@cache
def has_goal(scenario: str) -> bool:
    """Whether episodes of ``scenario`` can end in an arrival (the env's ``ScenarioFacts``; the others are judged
    by their mean speed)."""
    return envs.scenario_facts(scenario).has_goal


def is_learned(planner: str) -> bool:
    """Whether ``planner``'s arms are trained policies (one run per training seed: the training seed is the unit
    of their comparisons)."""
    return planner in PPO_PLANNERS


def known_planners() -> tuple[str, ...]:
    """Every planner the study can run: its own (:data:`PLANNER_NAMES`) and every planner registered with
    :func:`agents.rule_based.register_planner` (or loaded on first use, ``LAZY_PLANNERS``).

    >>> from agents.rule_based import register_planner
    >>> register_planner("my-doc-planner", lambda env, **kw: (lambda obs: 1), overwrite=True)
    >>> "my-doc-planner" in known_planners()
    True
    """
    from agents.rule_based import LAZY_PLANNERS, PLANNERS

    return tuple(dict.fromkeys((*PLANNER_NAMES, *PLANNERS, *LAZY_PLANNERS)))


def reads_visibility(planner: str) -> bool:
    """Whether a registered planner's arms get the visibility column (``vis=on``): its factory's
    ``reads_visibility`` attribute, default True (the column is there; a planner that ignores it is unaffected)."""
    from agents.rule_based import PLANNERS

    return bool(getattr(PLANNERS.get(planner), "reads_visibility", True))


def scenario_config(scenario: str, overrides: dict | None = None) -> dict:
    """The env config an arm of ``scenario`` runs with: :data:`SCENARIO_CONFIG`'s entry, with ``overrides`` (a
    part's ``--scenario-config`` entry) on top, key by key. A key of the study's config is kept unless given, so
    an override of one key (a 2D road-visibility arm) keeps the study's horizon and stays paired with its arms.

    >>> scenario_config("simvis/left-turn-v0", {"shadow": "2d"})
    {'duration': 30, 'shadow': '2d'}
    >>> scenario_config("simvis/intersection-v0", {"duration": 60})
    {'duration': 60}
    """
    return {**SCENARIO_CONFIG.get(scenario, {}), **(overrides or {})}


@dataclass(frozen=True)
class Arm:
    """One arm of the study.

    ``ppo_runs``: PPO run directories (one per training seed), empty for rule planners. ``ppo_model``: which model
    of each run a PPO arm evaluates, ``"final"`` (``model.zip``) or ``"best"`` (``best.zip``, the run's best
    learning-curve evaluation on the held-out seeds; the arm's name carries ``|model=best``). ``params``: planner
    parameter overrides as sorted ``(name, value)`` pairs (``IDMParams`` / ``VisibilityParams`` fields), used by
    the Pareto sweeps; empty at the defaults. ``env_extra``: the scenario's study-wide env config as JSON (None:
    :data:`SCENARIO_CONFIG`'s entry), e.g. a longer horizon.

    >>> Arm("simvis/merge-v0", "idm-mobil", "off", "oracle", params=(("time_gap", 1.0),)).name
    'idm-mobil|vis=off|oracle|time_gap=1'
    """

    scenario: str
    planner: str
    visibility: str
    perception: str
    ppo_runs: tuple[str, ...] = field(default=())
    params: tuple[tuple[str, float], ...] = field(default=())
    env_extra: str | None = None
    ppo_model: str = "final"

    def __post_init__(self) -> None:
        check_scenario(self.scenario)
        # env_extra first: the name (in the errors below) carries its road map
        extra = scenario_config(self.scenario) if self.env_extra in (None, "") else self.env_extra
        if not isinstance(extra, str):
            extra = json.dumps(extra, sort_keys=True)
        try:
            if not isinstance(json.loads(extra), dict):
                raise ValueError
        except ValueError:
            raise ValueError(f"arm env_extra must be a JSON object, got {self.env_extra!r}") from None
        object.__setattr__(self, "env_extra", extra)
        if self.planner not in PLANNER_NAMES and self.planner not in known_planners():
            raise ValueError(f"arm planner must be one of {known_planners()} (or registered with "
                             f"agents.rule_based.register_planner), got {self.planner!r}")
        if self.visibility in PPO_ROAD_ARMS and self.planner not in PPO_PLANNERS:
            raise ValueError(f"arm {self.planner}: visibility {self.visibility!r} (road visibility in the "
                             f"observation) is for the learned planners {PPO_PLANNERS} only")
        if self.visibility not in (*VISIBILITY_ARMS, *PPO_ROAD_ARMS):
            raise ValueError(f"arm visibility must be one of {(*VISIBILITY_ARMS, *PPO_ROAD_ARMS)}, "
                             f"got {self.visibility!r}")
        if self.visibility == "shuffled" and self.planner in PPO_PLANNERS:
            raise ValueError("the shuffled column is a control of the rule planners (PPO would need its own runs)")
        if self.ppo_model not in PPO_MODELS:
            raise ValueError(f"arm ppo_model must be one of {PPO_MODELS}, got {self.ppo_model!r}")
        if self.ppo_model != "final" and self.planner not in PPO_PLANNERS:
            raise ValueError(f"arm {self.planner}: ppo_model={self.ppo_model!r} is for PPO arms only")
        if self.planner in PPO_PLANNERS and not self.ppo_runs:
            raise ValueError(f"PPO arm {self.name} on {self.scenario} needs at least one trained run")
        object.__setattr__(self, "ppo_runs", tuple(str(r) for r in self.ppo_runs))
        object.__setattr__(self, "params", tuple(sorted((str(k), float(v)) for k, v in self.params)))

    @property
    def name(self) -> str:
        return self.family + "".join(f"|{k}={v:g}" for k, v in self.params)

    @property
    def family(self) -> str:
        """The arm without its parameters: the Pareto sweep a parameterised arm belongs to (the best-model arms of
        a PPO planner are a sweep of their own, and so are the arms on another road map than 3D: ``|map=2d``).

        >>> Arm("simvis/cutout-v0", "worst-case-hidden", "on", "calibrated", env_extra={"shadow": "2d"}).family
        'worst-case-hidden|vis=on|calibrated|map=2d'
        """
        model = "" if self.ppo_model == "final" else f"|model={self.ppo_model}"
        road = "" if self.road_map == "3d" else f"|map={self.road_map}"
        return f"{self.planner}|vis={self.visibility}|{self.perception}{model}{road}"

    @property
    def road_map(self) -> str:
        """The road visibility map the arm's env gives its planner, from ``env_extra``: ``"3d"`` (the default),
        ``"2d"`` (footprints of infinite height, ``shadow="2d"``), ``"lidar"`` (the detector's rays,
        ``shadow="lidar"``) or ``"constant"`` (nothing hidden, ``road_visibility_constant``). An arm on another
        map than 3D carries it in its name, so that it sits beside the 3D arm in one study.

        >>> Arm("simvis/cutout-v0", "idm-mobil", "off", "calibrated").road_map
        '3d'
        >>> Arm("simvis/cutout-v0", "idm-mobil", "off", "calibrated", env_extra={"road_visibility_constant": True}).name
        'idm-mobil|vis=off|calibrated|map=constant'
        """
        cfg = json.loads(self.env_extra)
        if cfg.get("road_visibility_constant"):
            return "constant"
        return str(cfg.get("shadow", "3d"))

    @property
    def variant(self) -> str:
        """What the name adds to planner, visibility and perception (``|model=best``, ``|map=2d``, parameters),
        ``""`` for none: arms of one variant are compared with each other."""
        return self.name[len(f"{self.planner}|vis={self.visibility}|{self.perception}"):]

    def env_config(self) -> dict:
        """The env config this arm is evaluated on (and its PPO runs must have been trained on)."""
        vis = "on" if self.visibility == "shuffled" else self.visibility
        return env_config(self.scenario, vis, self.perception, json.loads(self.env_extra))

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> Arm:
        return cls(**{**d, "ppo_runs": tuple(d.get("ppo_runs", ())),
                      "params": tuple(tuple(p) for p in d.get("params", ()))})


def check_scenario(scenario: str) -> str:
    """A simvis env id the study can run; a bare highway-env id (``highway-v0``) is refused with the fix."""
    import envs

    if not isinstance(scenario, str) or not scenario.startswith("simvis/"):
        hint = f"; use 'simvis/{scenario}'" if f"simvis/{scenario}" in envs.ENV_IDS else ""
        raise ValueError(f"scenario {scenario!r} is not a simvis env id: the study needs simvis's object ids, "
                         f"visibility and perception{hint}. Known: {sorted(envs.ENV_IDS)}")
    if scenario not in envs.ENV_IDS:
        raise ValueError(f"unknown scenario {scenario!r}; known: {sorted(envs.ENV_IDS)}")
    return scenario


def check_perceptions(names) -> tuple[str, ...]:
    """The perception modes, each checked against the env's registry (in the calling process, before any
    worker starts); an unknown one raises ``ValueError`` listing the modes."""
    from envs.perception import available_perceptions, get_perception

    out = []
    for name in names:
        try:
            get_perception(name)
        except ValueError:
            raise ValueError(f"perception {name!r} is not a perception mode; known: "
                             f"{sorted(set(available_perceptions()) | {'detector'})}") from None
        out.append(name)
    if not out:
        raise ValueError("no perception mode given")
    return tuple(out)


def rule_arms(scenario: str, perceptions=("oracle", "occluded"), planners=("idm-mobil", "visibility-rule"),
              env_extra: dict | None = None, controls=("constant",)) -> list[Arm]:
    """The rule-based arms of a scenario that make sense.

    ``idm-mobil`` and ``idm-creep`` ignore the visibility column: one arm per perception with it off
    (``idm-creep`` only where there is a junction to creep into: elsewhere it is ``idm-mobil``).
    ``visibility-rule`` uses it: on, under every perception, plus the column controls ``controls`` ("constant",
    "shuffled") under every non-oracle perception (under oracle perception nothing is hidden, so the controls add
    nothing). The ablations ``visibility-shadow-only`` / ``visibility-column-only`` get one arm (column on) per
    non-oracle perception.
    """
    x = None if env_extra is None else json.dumps(env_extra, sort_keys=True)
    arms = []
    for planner in ("idm-mobil", "idm-creep"):
        if planner in planners and (planner != "idm-creep" or has_junction(scenario)):
            arms += [Arm(scenario, planner, "off", p, env_extra=x) for p in perceptions]
    for rule in ("visibility-rule", "visibility-calibrated"):
        if rule in planners:
            arms += [Arm(scenario, rule, "on", p, env_extra=x) for p in perceptions]
            arms += [Arm(scenario, rule, vis, p, env_extra=x) for p in perceptions if p != "oracle"
                     for vis in ("constant", "shuffled") if vis in controls]
    for ablation in ("visibility-shadow-only", "visibility-column-only"):
        if ablation in planners:
            arms += [Arm(scenario, ablation, "on", p, env_extra=x) for p in perceptions if p != "oracle"]
    for planner in planners:  # a registered planner of the user's: one arm per perception
        if planner not in PLANNER_NAMES:
            if planner not in known_planners():
                raise ValueError(f"planner {planner!r} is not registered (agents.rule_based.register_planner); "
                                 f"known: {known_planners()}")
            vis = "on" if reads_visibility(planner) else "off"
            arms += [Arm(scenario, planner, vis, p, env_extra=x) for p in perceptions]
    return arms


def ppo_arm_specs(perceptions=("oracle", "occluded")) -> list[tuple[str, str]]:
    """(visibility, perception) of the PPO arms: all three visibility modes under non-oracle perception, off under
    oracle (the upper bound)."""
    out = [("off", "oracle")] if "oracle" in perceptions else []
    for p in perceptions:
        if p != "oracle":
            out += [("off", p), ("on", p), ("constant", p)]
    return out


def _learned_planner_pairs(planner: str, who: str, p: str, x: str) -> list[tuple[str, str, str]]:
    """The comparisons of one learned planner's arms under perception ``p`` (``x``: the arms' parameter suffix):
    the column against none and against a constant, the cost of ``p``, and each column against IDM+MOBIL under
    the same perception (the oracle arm against IDM+MOBIL under oracle perception)."""
    return [
        (f"{planner}|vis=on|{p}{x}", f"{planner}|vis=off|{p}{x}", f"{who} with vs without visibility"),
        (f"{planner}|vis=on|{p}{x}", f"{planner}|vis=constant|{p}{x}", f"{who} visibility vs constant column"),
        (f"{planner}|vis=off|{p}{x}", f"{planner}|vis=off|oracle{x}", f"cost of {p} perception for {who}"),
        (f"{planner}|vis=on|{p}{x}", f"idm-mobil|vis=off|{p}", f"{who} with visibility vs IDM+MOBIL"),
        (f"{planner}|vis=off|{p}{x}", f"idm-mobil|vis=off|{p}", f"{who} without visibility vs IDM+MOBIL"),
        (f"{planner}|vis=constant|{p}{x}", f"idm-mobil|vis=off|{p}", f"{who} constant column vs IDM+MOBIL"),
        (f"{planner}|vis=off|oracle{x}", "idm-mobil|vis=off|oracle", f"{who} vs IDM+MOBIL under oracle perception"),
    ]


def _road_pairs(planner: str, who: str, p: str, x: str) -> list[tuple[str, str, str]]:
    """The comparisons of a learned planner's road-visibility arms (:data:`PPO_ROAD_ARMS`) under perception ``p``
    (issue 30): road visibility against none, added to the column, against its all-visible control; and every
    visibility arm of the planner against the rule planners under the same perception (IDM+MOBIL for the road
    arms, the column arms have theirs; IDM+creep and the worst-case-hidden-road-user planner for all)."""
    arm = f"{planner}|vis={{}}|{p}{x}".format
    pairs = [
        (arm("road"), arm("off"), f"{who} with vs without road visibility"),
        (arm("both"), arm("on"), f"{who} road visibility added to the visibility column"),
        (arm("both"), arm("off"), f"{who} road visibility and column vs neither"),
        (arm("both"), arm("road"), f"{who} visibility column added to road visibility"),
        (arm("road"), arm("road-constant"), f"{who} road visibility vs its all-visible control"),
        (arm("road"), f"idm-mobil|vis=off|{p}", f"{who} with road visibility vs IDM+MOBIL"),
        (arm("both"), f"idm-mobil|vis=off|{p}", f"{who} with road visibility and column vs IDM+MOBIL"),
    ]
    for vis, what in (("road", "with road visibility"), ("both", "with road visibility and column"),
                      ("on", "with visibility"), ("off", "without visibility")):
        pairs += [(arm(vis), f"idm-creep|vis=off|{p}", f"{who} {what} vs IDM+creep"),
                  (arm(vis), f"worst-case-hidden|vis=on|{p}", f"{who} {what} vs the worst-case-hidden planner")]
    return pairs


def comparisons(arms: list[Arm]) -> list[tuple[str, str, str, str]]:
    """The paired comparisons (scenario, arm A, arm B, question) available among ``arms`` (default parameters)."""
    names = {(a.scenario, a.name) for a in arms}
    out = []
    for sc in sorted({a.scenario for a in arms}):
        perceptions = sorted({a.perception for a in arms if a.scenario == sc and a.perception != "oracle"})
        for p in perceptions:
            cands = [
                (f"idm-mobil|vis=off|{p}", "idm-mobil|vis=off|oracle", f"cost of {p} perception for IDM+MOBIL"),
                (f"visibility-rule|vis=on|{p}", f"idm-mobil|vis=off|{p}", "visibility rules vs IDM+MOBIL"),
                (f"visibility-rule|vis=on|{p}", f"idm-creep|vis=off|{p}", "visibility rules vs IDM+creep"),
                (f"idm-creep|vis=off|{p}", f"idm-mobil|vis=off|{p}", "unconditional creep vs IDM+MOBIL"),
                (f"visibility-rule|vis=on|{p}", f"visibility-rule|vis=constant|{p}",
                 "visibility column vs constant column (rules)"),
                (f"visibility-rule|vis=on|{p}", f"visibility-rule|vis=shuffled|{p}",
                 "visibility column vs shuffled column (rules)"),
                (f"visibility-rule|vis=on|{p}", f"visibility-shadow-only|vis=on|{p}",
                 "all visibility rules vs shadow rules only (what the column rules add)"),
                (f"visibility-rule|vis=on|{p}", f"visibility-column-only|vis=on|{p}",
                 "all visibility rules vs column rules only (what the shadow rules add)"),
                (f"visibility-calibrated|vis=on|{p}", f"idm-mobil|vis=off|{p}", "calibrated margins vs IDM+MOBIL"),
                (f"visibility-calibrated|vis=on|{p}", f"idm-creep|vis=off|{p}", "calibrated margins vs IDM+creep"),
                (f"visibility-calibrated|vis=on|{p}", f"visibility-calibrated|vis=constant|{p}",
                 "visibility column vs constant column (calibrated margins)"),
                (f"visibility-calibrated|vis=on|{p}", f"visibility-calibrated|vis=shuffled|{p}",
                 "visibility column vs shuffled column (calibrated margins)"),
                # the road maps of the worst-case-hidden planner (issue 25): P3, the constant-map control, and
                # the box map against the lidar's own under detector perception
                (f"worst-case-hidden|vis=on|{p}", f"worst-case-hidden|vis=on|{p}|map=2d",
                 "3D vs 2D road visibility (worst-case-hidden)"),
                (f"worst-case-hidden|vis=on|{p}", f"worst-case-hidden|vis=on|{p}|map=constant",
                 "road visibility vs the all-visible map (worst-case-hidden)"),
                (f"worst-case-hidden|vis=on|{p}", f"worst-case-hidden|vis=on|{p}|map=lidar",
                 "box-based vs lidar road visibility (worst-case-hidden)"),
            ]
            # PPO arms trained with a non-default collision penalty carry it (|collision_penalty=3): compare
            # them with each other at the same penalty, and with the rule planners.
            penalties = sorted({a.variant for a in arms if a.scenario == sc and a.planner in PPO_PLANNERS})
            for x in penalties:
                note = f" ({x[1:]})" if x else ""
                cands += [(a, b, q + note) for a, b, q in (
                    *_learned_planner_pairs("ppo", "PPO", p, x),
                    (f"ppo-guard|vis=on|{p}{x}", f"ppo-guard|vis=off|{p}{x}", "guarded PPO with vs without visibility"),
                    (f"ppo-guard|vis=on|{p}{x}", f"idm-mobil|vis=off|{p}", "guarded PPO with visibility vs IDM+MOBIL"),
                    (f"ppo-guard|vis=off|{p}{x}", f"idm-mobil|vis=off|{p}", "guarded PPO without visibility vs IDM+MOBIL"),
                    (f"ppo-guard|vis=off|{p}{x}", f"ppo|vis=off|{p}{x}", "PPO behind the lane-change guard vs without"),
                    (f"ppo-guard|vis=on|{p}{x}", f"ppo|vis=on|{p}{x}",
                     "PPO behind the lane-change guard vs without (visibility on)"),
                    *_learned_planner_pairs("ppo-attn", "attention PPO", p, x),
                    *_road_pairs("ppo", "PPO", p, x),
                    *_road_pairs("ppo-attn", "attention PPO", p, x),
                    (f"ppo-attn|vis=off|{p}{x}", f"ppo|vis=off|{p}{x}", "ego-attention vs MLP policy (PPO, visibility off)"),
                    (f"ppo-attn|vis=on|{p}{x}", f"ppo|vis=on|{p}{x}", "ego-attention vs MLP policy (PPO, visibility on)"),
                )]
            out += [(sc, a, b, q) for a, b, q in cands if (sc, a) in names and (sc, b) in names]
        # a registered planner of the user's against every baseline, under the same perception (oracle too)
        for a in arms:
            if a.scenario != sc or a.planner in PLANNER_NAMES or a.variant:
                continue
            for family, who in BASELINES:
                b = f"{family}|{a.perception}"
                if (sc, b) in names:
                    out.append((sc, a.name, b, f"{a.planner} vs {who}"))
    return list(dict.fromkeys(out))  # the oracle pairs come once per other perception: keep the first


def eval_seeds(n_episodes: int, seed_base: int = EVAL_SEED_BASE) -> list[int]:
    """The shared evaluation seeds ``seed_base + i``, ``i < n_episodes``."""
    if int(n_episodes) != n_episodes or n_episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {n_episodes!r}")
    return [seed_base + i for i in range(int(n_episodes))]


def make_jobs(arms: list[Arm], n_episodes: int, chunk: int, seed_base: int = EVAL_SEED_BASE) -> list[dict]:
    """One job per (arm, training seed, chunk of ``chunk`` evaluation seeds); ``chunk`` must be >= 1."""
    if int(chunk) != chunk or chunk < 1:
        raise ValueError(f"chunk (episodes per job) must be a positive integer, got {chunk!r}")
    seeds = eval_seeds(n_episodes, seed_base)
    jobs = []
    for arm in arms:
        runs = list(arm.ppo_runs) or [None]
        for k, run in enumerate(runs):
            for i in range(0, len(seeds), int(chunk)):
                jobs.append({"arm": arm.to_dict(), "train_index": k, "run": run, "seeds": seeds[i: i + int(chunk)]})
    return jobs
