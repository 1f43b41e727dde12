"""Perception modes: which scene objects the ego's observation lists, and with what visibility.

A perception mode is a plain function ``fn(ctx: PerceptionContext) -> Perception`` registered under a name::

    from envs.perception import Perception, register_perception

    def detector(ctx):
        listed = my_detector_says_seen(ctx.env, ctx.scene)        # (N,) bool, one per scene row
        return Perception(listed=listed, visibility=predicted_vis)  # visibility: (N,) in [0, 1], or None

    register_perception("detector", detector, defaults={"checkpoint": None})

then ``gym.make("simvis/highway-v0", config={"perception": "detector", "perception_config": {...}})``.
``perception_config`` is merged over the registered ``defaults``; an unknown key fails at make time.
Registration must happen before ``gym.make`` (e.g. on import of the module that defines the mode); ``"detector"``
(``envs/detector_perception.py``) is imported on first use.

Built in:

* ``"oracle"`` -- highway-env's own: lists everything (it sees through other vehicles).
* ``"occluded"`` -- lists the objects within ``perception_range`` whose true visibility is at least
  ``min_visibility``: what a real sensor misses it does not report.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

from .scene import Scene


@dataclass(frozen=True)
class PerceptionContext:
    """What a perception mode gets at every observation.

    Attributes
    ----------
    env
        The unwrapped simvis env (read only, please).
    scene
        :class:`envs.scene.Scene`: boxes (N, 7) in the ego frame, ids, classes, occluders.
    visibility
        (N,) float64, true visibility of each scene row from the sensor (0 beyond ``perception_range``).
    in_range
        (N,) bool, row whose nearest point in the ground plane is within ``perception_range`` metres.
    origin
        (3,) sensor position in the ego frame.
    min_visibility
        The env's ``min_visibility``.
    config
        This mode's ``perception_config`` merged over its registered defaults (validated at make time).
    velocity
        (N, 2) float64, true velocity ``(vx, vy)`` of each row in the ego frame, m/s.
    time
        Seconds since the episode's reset (policy steps times the policy period).
    dt
        Seconds between two observations (the policy period).
    rng
        This episode's perception generator (seeded from the reset seed, separate from highway-env's and from
        the one that sizes vehicles): stochastic modes draw from it so that ``reset(seed=s)`` replays them.
    memory
        A dict that lives for one episode (cleared at every reset): stateful modes (trackers) keep their state
        here.
    """

    env: Any
    scene: Scene
    visibility: np.ndarray
    in_range: np.ndarray
    origin: np.ndarray
    min_visibility: float
    config: Mapping[str, Any] = field(default_factory=dict)
    velocity: np.ndarray | None = None
    time: float = 0.0
    dt: float = 1.0
    rng: np.random.Generator | None = None
    memory: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Perception:
    """A perception mode's answer: which rows are listed, and what is perceived of them.

    Every field but ``listed`` may be ``None``, meaning "the truth": modes written before perceived states
    existed (``Perception(listed=...)`` or ``Perception(listed=..., visibility=...)``) keep working, and
    ``oracle`` / ``occluded`` are the identity on states.

    Attributes
    ----------
    listed
        (N,) bool, whether each scene row appears in the observation.
    visibility
        (N,) float64 in [0, 1], the visibility the mode *reports* for each row (the observation's
        ``visibility`` column; e.g. a detector's predicted visibility). ``None``: the true visibility.
    boxes
        (N, 7) float64, the perceived box of each row in the ego frame (position, size, heading). ``None``: the
        true boxes. Only listed rows are read.
    velocity
        (N, 2) float64, the perceived velocity ``(vx, vy)`` in the ego frame, m/s. ``None``: the true one.
    """

    listed: np.ndarray
    visibility: np.ndarray | None = None
    boxes: np.ndarray | None = None
    velocity: np.ndarray | None = None


@dataclass(frozen=True)
class PerceivedRows:
    """A checked perception answer, every field filled (see :func:`run_perception`)."""

    listed: np.ndarray  # (N,) bool
    visibility: np.ndarray  # (N,) reported visibility
    boxes: np.ndarray  # (N, 7) perceived boxes, ego frame
    velocity: np.ndarray  # (N, 2) perceived velocity, ego frame
    identity: bool  # True when boxes and velocity are the truth (no perception error)


PerceptionFn = Callable[[PerceptionContext], Perception]
ConfigCheck = Callable[[Mapping[str, Any]], None]


@dataclass(frozen=True)
class _Entry:
    fn: PerceptionFn
    defaults: Mapping[str, Any]
    validate: ConfigCheck | None


_REGISTRY: dict[str, _Entry] = {}

#: Modes living in their own module, imported on first use (so ``config={"perception": "detector"}`` works
#: without importing that module first).
_LAZY_MODULES: dict[str, str] = {"detector": "envs.detector_perception"}


def register_perception(
    name: str,
    fn: PerceptionFn,
    *,
    defaults: Mapping[str, Any] | None = None,
    validate: ConfigCheck | None = None,
    overwrite: bool = False,
) -> None:
    """Register a perception mode under ``name`` (``config["perception"] = name``).

    Parameters
    ----------
    name
        The mode's name.
    fn
        ``fn(ctx: PerceptionContext) -> Perception``, called at every observation.
    defaults
        Its ``perception_config`` keys and default values (the only keys it accepts).
    validate
        ``validate(config)`` checks the merged ``perception_config`` once, at make time (``gym.make`` and
        ``reset(options={"config": ...})``), and raises ``ValueError`` naming the bad key and value.
    overwrite
        Replace an existing mode of that name instead of raising.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"perception name must be a non-empty string, got {name!r}")
    if not callable(fn):
        raise ValueError(f"perception {name!r}: fn must be callable, got {fn!r}")
    if name in _REGISTRY and not overwrite:
        raise ValueError(f"perception {name!r} is already registered (pass overwrite=True to replace it)")
    if validate is not None and not callable(validate):
        raise ValueError(f"perception {name!r}: validate must be callable or None, got {validate!r}")
    _REGISTRY[name] = _Entry(fn, MappingProxyType(dict(defaults or {})), validate)


def unregister_perception(name: str) -> None:
    """Remove a registered mode (the built-in ``oracle`` and ``occluded`` stay)."""
    if name in ("oracle", "occluded"):
        raise ValueError(f"perception {name!r} is built in and cannot be removed")
    if name not in _REGISTRY:
        raise ValueError(f"perception {name!r} is not registered; registered: {available_perceptions()}")
    del _REGISTRY[name]


def available_perceptions() -> list[str]:
    """Names of the perception modes: the registered ones and those imported on first use (``detector``)."""
    return sorted(set(_REGISTRY) | set(_LAZY_MODULES))


def is_registered(name: str) -> bool:
    """Whether a mode of that name is registered now (modes imported on first use are not, until then)."""
    return name in _REGISTRY


def get_perception(name: str) -> tuple[PerceptionFn, Mapping[str, Any]]:
    """The function and defaults registered under ``name``; ``ValueError`` listing the known names if none."""
    if isinstance(name, str) and name not in _REGISTRY and name in _LAZY_MODULES:
        importlib.import_module(_LAZY_MODULES[name])  # registers itself on import
    try:
        e = _REGISTRY[name]
    except (KeyError, TypeError):
        raise ValueError(
            f"config key 'perception': unknown mode {name!r}; registered: {available_perceptions()}"
        ) from None
    return e.fn, e.defaults


def resolve_perception_config(name: str, config: object) -> dict[str, Any]:
    """``perception_config`` merged over the mode's defaults and checked by the mode's ``validate`` hook.

    Raises ``ValueError`` naming an unknown key or a bad value.
    """
    _, defaults = get_perception(name)
    if not isinstance(config, Mapping):
        raise ValueError(f"config key 'perception_config': expected a dict, got {config!r}")
    unknown = sorted(set(config) - set(defaults))
    if unknown:
        raise ValueError(
            f"config key 'perception_config': unknown key(s) {unknown} for perception {name!r}; "
            f"known: {sorted(defaults)}"
        )
    merged = {**defaults, **config}
    check = _REGISTRY[name].validate
    if check is not None:
        check(merged)
    return merged


def _checked(name: str, field_name: str, value, shape: tuple, listed: np.ndarray) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"perception {name!r}: {field_name!r} has shape {arr.shape}, expected {shape}")
    # reshape to (rows, values per row) explicitly: -1 cannot be inferred when there are no rows
    bad = ~np.isfinite(arr).reshape(len(arr), int(np.prod(shape[1:], dtype=int))).all(axis=1) & listed
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise ValueError(f"perception {name!r}: {field_name!r} row {row} is not finite: {arr[row]}")
    return arr


def run_perception(name: str, ctx: PerceptionContext) -> PerceivedRows:
    """Run a mode and check its answer; fields it left ``None`` are filled with the truth."""
    fn, _ = get_perception(name)
    out = fn(ctx)
    n = len(ctx.scene.boxes)
    if not isinstance(out, Perception):
        raise ValueError(f"perception {name!r} returned {type(out).__name__}, expected envs.perception.Perception")
    listed = np.asarray(out.listed, dtype=bool).reshape(-1)
    if listed.shape != (n,):
        raise ValueError(f"perception {name!r}: 'listed' has shape {listed.shape}, expected ({n},)")
    if out.visibility is None:
        vis = ctx.visibility
    else:
        vis = np.asarray(out.visibility, dtype=np.float64).reshape(-1)
        if vis.shape != (n,):
            raise ValueError(f"perception {name!r}: 'visibility' has shape {vis.shape}, expected ({n},)")
        bad = ~np.isfinite(vis) | (vis < 0) | (vis > 1)
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise ValueError(f"perception {name!r}: visibility row {row} is {vis[row]} (must be in [0, 1])")
    true_vel = np.zeros((n, 2)) if ctx.velocity is None else ctx.velocity
    boxes = ctx.scene.boxes if out.boxes is None else _checked(name, "boxes", out.boxes, (n, 7), listed)
    vel = true_vel if out.velocity is None else _checked(name, "velocity", out.velocity, (n, 2), listed)
    return PerceivedRows(listed, vis, boxes, vel, identity=out.boxes is None and out.velocity is None)


def oracle(ctx: PerceptionContext) -> Perception:
    """highway-env's own perception: every object is listed (it sees through other vehicles)."""
    return Perception(listed=np.ones(len(ctx.scene.boxes), dtype=bool))


def occluded(ctx: PerceptionContext) -> Perception:
    """List the objects within range whose true visibility is at least ``min_visibility``."""
    return Perception(listed=ctx.in_range & (ctx.visibility >= ctx.min_visibility))


register_perception("oracle", oracle)
register_perception("occluded", occluded)
