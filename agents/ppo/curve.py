"""Learning curves: deterministic evaluations on held-out seeds, kept as CSV + PNG beside the run."""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from simvis.io import write_atomic

from .config import VALIDATION_SEED_BASE

#: Columns of ``curve.csv`` (one row per evaluation).
CURVE_COLUMNS = (
    "step", "episodes", "collision_rate", "arrival_rate", "timeout_rate", "mean_return", "mean_steps",
    "mean_speed", "train_wall_s",
)

__all__ = ["CURVE_COLUMNS", "best_row", "evaluate", "plot_curves", "read_curve", "validation_seeds", "write_curve"]


def validation_seeds(n: int) -> list[int]:
    """The held-out seeds of a learning-curve evaluation: ``VALIDATION_SEED_BASE + i``, ``i < n``."""
    return [VALIDATION_SEED_BASE + i for i in range(int(n))]


def best_row(rows: Sequence[dict]) -> dict | None:
    """The evaluation a run's ``best.zip`` keeps: the highest ``mean_return`` (the safety-first reward, which
    ranks a crash below any arrival), the earliest of equals; None for an empty curve.

    The curve's episodes choose this row, so its rates are an optimistic estimate of the chosen model: report
    the model on other seeds (the study's test seeds start at ``EVAL_SEED_BASE``).

    >>> best_row([{"step": 0, "mean_return": 0.2}, {"step": 10, "mean_return": 0.6}, {"step": 20, "mean_return": 0.6}])
    {'step': 10, 'mean_return': 0.6}
    >>> best_row([]) is None
    True
    """
    best = None
    for r in rows:
        if best is None or float(r["mean_return"]) > float(best["mean_return"]):
            best = r
    return best


def evaluate(predict: Callable[[np.ndarray], int], env, seeds: Sequence[int],
             reset: Callable[[], None] | None = None, gamma: float | None = None) -> dict:
    """Run one episode per seed with ``predict(obs) -> action``; the rates and means of :data:`CURVE_COLUMNS`.

    ``env``: the run's training env without ``Monitor`` (``make_train_env(cfg, monitor=False)``), so the return
    is the safety-first reward. An episode counts as arrived if the env's ``info["arrived"]`` was set and it did not
    crash, as a timeout if its last ``info["outcome"]`` is ``"timeout"`` (the env's own reading, :mod:`envs.episode`). ``reset()`` (if given) is called before each episode. With
    ``gamma`` the result adds ``mean_discounted_return``: the objective PPO maximises, from the first step (not a
    curve column).
    """
    crashed, arrived, timeout, returns, steps, speeds, discounted = [], [], [], [], [], [], []
    for s in seeds:
        obs, info = env.reset(seed=int(s))
        if reset is not None:
            reset()
        done, ret, n, crash, arr, v, disc, weight = False, 0.0, 0, False, False, [], 0.0, 1.0
        while not done:
            obs, r, terminated, truncated, info = env.step(predict(obs))
            ret += float(r)
            disc += weight * float(r)
            weight *= gamma if gamma is not None else 0.0
            n += 1
            v.append(float(info["speed"]))
            crash = crash or bool(info["crashed"])
            arr = arr or bool(info["arrived"])
            done = bool(terminated or truncated)
        crashed.append(crash)
        arrived.append(arr and not crash)
        timeout.append(info["outcome"] == "timeout" and not crash and not arr)
        returns.append(ret)
        discounted.append(disc)
        steps.append(n)
        speeds.append(float(np.mean(v)) if v else 0.0)
    out = {
        "episodes": len(seeds), "collision_rate": float(np.mean(crashed)), "arrival_rate": float(np.mean(arrived)),
        "timeout_rate": float(np.mean(timeout)), "mean_return": float(np.mean(returns)),
        "mean_steps": float(np.mean(steps)), "mean_speed": float(np.mean(speeds)),
    }
    if gamma is not None:
        out["mean_discounted_return"] = float(np.mean(discounted))
    return out


def read_curve(path: str | os.PathLike) -> list[dict]:
    """The rows of a ``curve.csv`` (numbers as float, ``step`` and ``episodes`` as int); [] if it is missing."""
    path = Path(path)
    if not path.exists():
        return []
    rows = []
    with path.open(newline="") as f:
        for line, r in enumerate(csv.DictReader(f), start=2):
            try:
                rows.append({k: (int(r[k]) if k in ("step", "episodes") else float(r[k])) for k in CURVE_COLUMNS})
            except (KeyError, TypeError, ValueError) as e:
                raise ValueError(f"{path}:{line}: bad learning-curve row {r!r} ({e})") from None
    return rows


def write_curve(path: str | os.PathLike, rows: Sequence[dict]) -> Path:
    """Write the rows as ``curve.csv`` atomically."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CURVE_COLUMNS, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: r[k] for k in CURVE_COLUMNS})
    return write_atomic(path, lambda f: f.write(buf.getvalue()))


def plot_curves(path: str | os.PathLike, curves: dict[str, Sequence[dict]], title: str = "") -> Path:
    """One PNG: eval collision rate, arrival rate, mean speed and return against env steps, one line per named
    curve. Names ``"<arm> s<seed>"`` share a colour per arm and a line style per seed."""
    from matplotlib.figure import Figure  # no pyplot: the library never picks a backend for the caller

    keys = ("collision_rate", "arrival_rate", "mean_speed", "mean_return")
    titles = ("eval collision rate", "eval arrival rate", "eval mean speed (m/s)", "eval return (safety-first reward)")
    fig = Figure(figsize=(16, 3.8), constrained_layout=True)
    axes = fig.subplots(1, 4)
    arms = sorted({name.rsplit(" s", 1)[0] for name in curves})
    styles = ("-", "--", ":", "-.")
    for name, rows in sorted(curves.items()):
        if not rows:
            continue
        arm, _, seed = name.rpartition(" s")
        color = f"C{arms.index(arm) % 10}" if arm in arms else None
        ls = styles[int(seed) % len(styles)] if seed.isdigit() else "-"
        x = [r["step"] for r in rows]
        for ax, key in zip(axes, keys):
            ax.plot(x, [r[key] for r in rows], marker="o", ms=3, color=color, ls=ls, label=name)
    for ax, t in zip(axes, titles):
        ax.set_xlabel("env steps")
        ax.set_title(t, fontsize=10)
        ax.grid(alpha=0.3)
    for ax in axes[:2]:
        ax.set_ylim(-0.03, 1.03)
    if len(curves) > 1 or title:
        axes[0].legend(fontsize=6)
    if title:
        fig.suptitle(title, fontsize=10)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    return write_atomic(path, lambda f: f.write(buf.getvalue()), mode="wb")
