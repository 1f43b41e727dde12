"""Copy PPO runs out of a training folder as they stood at their last finished session.

Long grids train in a separate working tree (the code they started with) while the main tree moves on; their
finished parts are committed from the main tree. A run that is mid-session has a ``config.json`` and a
``curve.csv`` ahead of its ``model.zip`` (the last finished session's model): :func:`copy_run` writes the
published files (``config.json``, ``model.zip``, ``curve.csv``, ``curve.png``, and ``best.zip`` where it is the best
evaluation of the cut curve) cut back to the model's step, so a published run is always one consistent run. The
published ``best.zip`` is an :func:`evaluation_copy` (no optimiser state: a third of the size).

What git gets (results/MANIFEST.json, scripts/make_manifest.py): the config and curves of every run, and a model
only where a published study table evaluates it, one file per run. The .gitignore keeps ``results/**/*.zip`` out,
so a rung's republished models stay local; ``git add -f $(python scripts/make_manifest.py --models-to-commit)``
adds the ones a committed study summary uses, and ``tests/test_manifest.py`` fails on a committed model no
table uses (models committed before this rule stay, unchanged). ``--resume`` from a fresh clone therefore needs
the run's ``model.zip`` from the machine that trained it, where the table used ``best.zip``.

>>> from agents.ppo.publish import PUBLISHED_FILES
>>> PUBLISHED_FILES
('config.json', 'model.zip', 'curve.csv', 'curve.png', 'best.zip')
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from simvis.io import write_atomic, write_json_atomic

from .config import PPOConfig
from .curve import best_row, plot_curves, read_curve, write_curve
from .report import find_runs
from .run import BEST_MODEL, read_run_config, saved_steps

__all__ = ["OPTIMIZER_MEMBER", "PUBLISHED_FILES", "copy_finished", "copy_run", "evaluation_copy", "run_as_saved"]

PUBLISHED_FILES = ("config.json", "model.zip", "curve.csv", "curve.png", "best.zip")


#: The member of an SB3 model file that holds the optimiser's state (Adam's two moments per weight).
OPTIMIZER_MEMBER = "policy.optimizer.pth"


def evaluation_copy(model_zip: bytes, name: str = "model") -> bytes:
    """An SB3 model file's bytes with the optimiser's state emptied: what evaluating the model needs, at about a
    third of the size (the Adam moments are two more copies of every weight).

    The parameter groups (learning rate, betas) stay, so ``PPO.load`` reads the copy as it reads the original;
    the policy's weights and every other member are the original's bytes, so its actions are the same (tested).
    Training on from a copy starts Adam afresh: resuming uses ``model.zip``, which keeps its state. ``name``
    names the file in errors (one line: not a zip, or no optimiser member).
    """
    import io
    import zipfile

    import torch

    try:
        src = zipfile.ZipFile(io.BytesIO(model_zip))
    except zipfile.BadZipFile as e:
        raise ValueError(f"{name}: not an SB3 model file ({e})") from None
    if OPTIMIZER_MEMBER not in src.namelist():
        raise ValueError(f"{name}: no {OPTIMIZER_MEMBER} member (members: {', '.join(src.namelist())})")
    out = io.BytesIO()
    with src, zipfile.ZipFile(out, "w") as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename == OPTIMIZER_MEMBER:
                state = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
                buf = io.BytesIO()
                torch.save({**state, "state": {}}, buf)
                data = buf.getvalue()
            dst.writestr(info, data)
    return out.getvalue()


def run_as_saved(run_dir: str | os.PathLike) -> tuple[bytes, dict, list[dict], bytes | None]:
    """A run's model bytes, ``config.json``, curve rows and best-model bytes as of its ``model.zip``.

    The model is read first (it is written atomically, once per finished session); the config's sessions and the
    curve's rows after the model's step belong to a session still running (or interrupted) and are left out.
    The best model (``best.zip``) is kept where it is the best evaluation of those rows, else None (the best so
    far is a later evaluation's, or the run has none).
    Raises ValueError, naming the file, where the run has no model, or no session or evaluation ends at its step.
    """
    run_dir = Path(run_dir)
    model_path = run_dir / "model.zip"
    if not model_path.exists():
        raise ValueError(f"{run_dir}: no model.zip (no session of this run has finished)")
    model = model_path.read_bytes()
    step = saved_steps(model, name=str(model_path))
    cfg = read_run_config(run_dir)
    sessions = [s for s in cfg.get("sessions", []) if s["to_step"] <= step]
    if not sessions or sessions[-1]["to_step"] != step:
        ends = [s["to_step"] for s in cfg.get("sessions", [])]
        raise ValueError(f"{run_dir / 'config.json'}: no session ends at model.zip's step {step} (sessions end at "
                         f"{ends})")
    rows = [r for r in read_curve(run_dir / "curve.csv") if r["step"] <= step]
    if not rows or rows[-1]["step"] != step:
        raise ValueError(f"{run_dir / 'curve.csv'}: no evaluation at model.zip's step {step} (last row "
                         f"{rows[-1]['step'] if rows else None})")
    cfg = {**cfg, "trained_steps": step, "sessions": sessions,
           "compute_s": round(sum(s["wall_s"] for s in sessions), 1)}
    best_path = run_dir / BEST_MODEL
    best = best_path.read_bytes() if best_path.exists() else None
    if best is not None and saved_steps(best, name=str(best_path)) != best_row(rows)["step"]:
        best = None
    return model, cfg, rows, best


def copy_run(src: str | os.PathLike, dst: str | os.PathLike) -> int:
    """Replace ``dst`` by run ``src`` as of its ``model.zip`` (:func:`run_as_saved`); returns the model's step.

    Only :data:`PUBLISHED_FILES` are written (no checkpoints, no TensorBoard log). They are written into a
    temporary sibling folder that then takes ``dst``'s place, so an interrupted copy leaves the old ``dst`` whole.
    """
    return _replace_run(Path(dst), *run_as_saved(src))


def _replace_run(dst: Path, model: bytes, cfg: dict, rows: list[dict], best: bytes | None) -> int:
    tmp = dst.with_name(f".{dst.name}.tmp-{os.getpid()}")
    old = dst.with_name(f".{dst.name}.old-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    write_atomic(tmp / "model.zip", lambda f: f.write(model), mode="wb")
    if best is not None:  # the published best model is for evaluation: no optimiser state (evaluation_copy)
        best = evaluation_copy(best, name=str(dst / BEST_MODEL))
        write_atomic(tmp / BEST_MODEL, lambda f: f.write(best), mode="wb")
    write_json_atomic(tmp / "config.json", cfg)
    write_curve(tmp / "curve.csv", rows)
    name = PPOConfig.from_dict(cfg["ppo_config"]).name
    plot_curves(tmp / "curve.png", {name: rows}, title=name)
    if dst.exists():
        dst.rename(old)
    tmp.rename(dst)
    shutil.rmtree(old, ignore_errors=True)
    return cfg["trained_steps"]


def _published_steps(run_dir: Path) -> int | None:
    if not (run_dir / "config.json").exists():
        return None
    return int(read_run_config(run_dir)["trained_steps"])


def copy_finished(src_root: str | os.PathLike, dst_root: str | os.PathLike) -> list[dict]:
    """Copy every run under ``src_root`` whose model is newer than its namesake under ``dst_root``.

    Returns one row per run: ``run`` (its path relative to ``src_root``), ``step`` (of the source's model),
    ``before`` (the destination's steps, None if new) and ``action``: ``"copied"``, ``"copied: best.zip"`` (same
    step, but the destination lacks the source's best model: published before runs kept one), ``"unchanged"`` (same
    step), ``"kept: destination ahead"`` or ``"skipped: no model.zip yet"`` (its first session is still running). A run
    whose files disagree raises ValueError naming the file, before anything is written.
    """
    src_root, dst_root = Path(src_root), Path(dst_root)
    if src_root.resolve() == dst_root.resolve():
        raise ValueError(f"copy_finished: source and destination are the same folder ({src_root})")
    plan = []
    for run in find_runs(src_root):
        rel = run.relative_to(src_root)
        # every run is read and checked first (a bad one stops the copy before it starts), and what was checked
        # is what gets written: no second read that could meet a newer model
        saved = run_as_saved(run) if (run / "model.zip").exists() else None
        step = saved[1]["trained_steps"] if saved else None
        plan.append((saved, rel, step, _published_steps(dst_root / rel)))
    rows = []
    for saved, rel, step, before in plan:
        if step is None:
            action = "skipped: no model.zip yet"
        elif before is None or step > before:
            _replace_run(dst_root / rel, *saved)
            action = "copied"
        elif step == before and saved[3] is not None and not (dst_root / rel / BEST_MODEL).exists():
            _replace_run(dst_root / rel, *saved)
            action = "copied: best.zip"
        else:
            action = "unchanged" if step == before else "kept: destination ahead"
        rows.append({"run": str(rel), "step": step, "before": before, "action": action})
    return rows
