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

    Attributes:
        env: the unwrapped simvis env (read only, please).
        scene: :class:`envs.scene.Scene` -- boxes (N, 7) in the ego frame, ids, classes, occluders.
        visibility: (N,) float64, true visibility of each scene row from the sensor (0 beyond
            ``perception_range``).
        in_range: (N,) bool, row within ``perception_range`` (metres, centre distance in the ground plane).
        origin: (3,) sensor position in the ego frame.
        min_visibility: the env's ``min_visibility``.
        config: this mode's ``perception_config`` merged over its registered defaults.
    """

    env: Any
    scene: Scene
    visibility: np.ndarray
    in_range: np.ndarray
    origin: np.ndarray
    min_visibility: float
    config: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Perception:
    """A perception mode's answer.

    Attributes:
        listed: (N,) bool, whether each scene row may appear in the observation.
        visibility: (N,) float64 in [0, 1] put in the observation's ``visibility`` column for listed rows
            (e.g. a detector's predicted visibility); ``None`` means the true visibility.
    """

    listed: np.ndarray
    visibility: np.ndarray | None = None


PerceptionFn = Callable[[PerceptionContext], Perception]


@dataclass(frozen=True)
class _Entry:
    fn: PerceptionFn
    defaults: Mapping[str, Any]


_REGISTRY: dict[str, _Entry] = {}

#: Modes living in their own module, imported on first use (so ``config={"perception": "detector"}`` works
#: without importing that module first).
_LAZY_MODULES: dict[str, str] = {"detector": "envs.detector_perception"}


def register_perception(
    name: str, fn: PerceptionFn, *, defaults: Mapping[str, Any] | None = None, overwrite: bool = False
) -> None:
    """Register a perception mode under ``name`` (``config["perception"] = name``).

    Args:
        name: the mode's name.
        fn: ``fn(ctx: PerceptionContext) -> Perception``.
        defaults: its ``perception_config`` keys and default values (the only keys it accepts).
        overwrite: replace an existing mode of that name instead of raising.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"perception name must be a non-empty string, got {name!r}")
    if not callable(fn):
        raise ValueError(f"perception {name!r}: fn must be callable, got {fn!r}")
    if name in _REGISTRY and not overwrite:
        raise ValueError(f"perception {name!r} is already registered (pass overwrite=True to replace it)")
    _REGISTRY[name] = _Entry(fn, MappingProxyType(dict(defaults or {})))


def unregister_perception(name: str) -> None:
    """Remove a registered mode (the built-in ``oracle`` and ``occluded`` stay)."""
    if name in ("oracle", "occluded"):
        raise ValueError(f"perception {name!r} is built in and cannot be removed")
    if name not in _REGISTRY:
        raise ValueError(f"perception {name!r} is not registered; registered: {available_perceptions()}")
    del _REGISTRY[name]


def available_perceptions() -> list[str]:
    """Names of the registered perception modes."""
    return sorted(_REGISTRY)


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
    """``perception_config`` merged over the mode's defaults; ``ValueError`` naming an unknown key."""
    _, defaults = get_perception(name)
    if not isinstance(config, Mapping):
        raise ValueError(f"config key 'perception_config': expected a dict, got {config!r}")
    unknown = sorted(set(config) - set(defaults))
    if unknown:
        raise ValueError(
            f"config key 'perception_config': unknown key(s) {unknown} for perception {name!r}; "
            f"known: {sorted(defaults)}"
        )
    return {**defaults, **config}


def run_perception(name: str, ctx: PerceptionContext) -> tuple[np.ndarray, np.ndarray]:
    """Run a mode and check its answer: (listed (N,) bool, observed visibility (N,) float64)."""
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
    return listed, vis


def oracle(ctx: PerceptionContext) -> Perception:
    """highway-env's own perception: every object is listed (it sees through other vehicles)."""
    return Perception(listed=np.ones(len(ctx.scene.boxes), dtype=bool))


def occluded(ctx: PerceptionContext) -> Perception:
    """List the objects within range whose true visibility is at least ``min_visibility``."""
    return Perception(listed=ctx.in_range & (ctx.visibility >= ctx.min_visibility))


register_perception("oracle", oracle)
register_perception("occluded", occluded)
