"""Training: batches from in-memory frames, one optimisation step, resumable state, and the resumable,
time-budgeted loop (:func:`train`) that ``scripts/train_detector.py`` runs."""

from __future__ import annotations

import os
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from ..io import write_atomic
from .config import DetectorConfig
from .data import augment, crop_points, ground_truth
from .detector import Detector
from .targets import collate_targets, detection_loss, frame_targets


@dataclass
class TrainFrame:
    """A training frame held in memory: cropped points (P, 3) float32 and its ground truth."""

    points: NDArray[np.float32]
    gt: dict[str, NDArray]


def prepare_frames(frames: Iterable[Mapping[str, NDArray]], config: DetectorConfig,
                   min_points: int = 1) -> list[TrainFrame]:
    """Crop the points to the grid and extract the ground truth of each dataset frame."""
    return [TrainFrame(crop_points(f["points"], config), ground_truth(f, config, min_points)) for f in frames]


def make_batch(frames: Sequence[TrainFrame], config: DetectorConfig, rng: np.random.Generator | None,
               flip: bool = True, max_rotation: float = 0.0) -> tuple[list[torch.Tensor], dict[str, torch.Tensor]]:
    """Points and collated targets of a batch; augmented when ``rng`` is given. Ignored boxes get no target."""
    clouds, targets = [], []
    for f in frames:
        p, gt = (f.points, f.gt) if rng is None else augment(f.points, f.gt, rng, flip, max_rotation)
        keep = ~gt["ignore"]
        t = frame_targets(gt["boxes"][keep], gt["labels"][keep], config, {"visibility": gt["visibility"][keep]})
        clouds.append(torch.from_numpy(np.ascontiguousarray(p)))
        targets.append(t)
    return clouds, collate_targets(targets, config)


class Trainer:
    """Adam with a one-cycle learning rate over ``iters`` steps, batches drawn by a seeded generator.

    Everything that decides the run (weights, optimiser, schedule, sampling RNG, step) is in :meth:`state_dict`,
    so a run resumed from a checkpoint continues exactly as it would have.
    """

    def __init__(self, config: DetectorConfig, frames: Sequence[TrainFrame], *, iters: int, batch_size: int = 4,
                 lr: float = 3e-3, weight_decay: float = 0.01, seed: int = 0, flip: bool = True,
                 max_rotation: float = 0.1) -> None:
        if len(frames) == 0:
            raise ValueError("Trainer: no training frames")
        if iters <= 0 or batch_size <= 0:
            raise ValueError(f"Trainer: iters={iters} and batch_size={batch_size} must be positive")
        torch.manual_seed(seed)
        self.detector = Detector(config)
        # reseed after building: with and without the visibility head, training draws the same random numbers
        torch.manual_seed(seed + 1)
        self.config = config
        self.frames = list(frames)
        self.iters, self.batch_size = int(iters), int(batch_size)
        self.flip, self.max_rotation = flip, max_rotation
        self.rng = np.random.default_rng(seed)
        self.step_count = 0
        self.history: list[dict[str, float]] = []
        model = self.detector.model
        self.optimizer = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=weight_decay)
        self.scheduler = torch.optim.lr_scheduler.OneCycleLR(
            self.optimizer, max_lr=lr, total_steps=self.iters, pct_start=0.3, div_factor=10, final_div_factor=100
        )

    @property
    def done(self) -> bool:
        return self.step_count >= self.iters

    def step(self) -> dict[str, float]:
        """One optimisation step on a random batch; returns the loss parts (``loss`` = weighted total)."""
        idx = self.rng.choice(len(self.frames), size=min(self.batch_size, len(self.frames)), replace=False)
        clouds, targets = make_batch([self.frames[i] for i in idx], self.config, self.rng, self.flip,
                                     self.max_rotation)
        model = self.detector.model
        model.train()
        total, parts = detection_loss(model(clouds), targets, self.config)
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        self.optimizer.step()
        if self.step_count < self.iters - 1:
            self.scheduler.step()
        self.step_count += 1
        model.eval()
        rec = {"loss": float(total.detach()), **parts}
        self.history.append(rec)
        return rec

    def state_dict(self) -> dict[str, Any]:
        return {
            "detector": self.detector.state(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "rng": self.rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
            "step": self.step_count,
            "iters": self.iters,
            "history": self.history,
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        if int(state["iters"]) != self.iters:
            raise ValueError(f"resume: checkpoint was for iters={state['iters']}, this run has iters={self.iters}")
        det = Detector.from_state(state["detector"])
        if det.config != self.config:
            raise ValueError("resume: the checkpoint's DetectorConfig differs from this run's")
        self.detector.model.load_state_dict(det.model.state_dict())
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
        self.step_count = int(state["step"])
        self.history = list(state["history"])


@dataclass
class TrainResult:
    """What :func:`train` returns: the trained detector, whether the time budget cut it short, and the time."""

    detector: Detector
    trainer: Trainer
    truncated: bool
    elapsed_s: float


def train(
    config: DetectorConfig,
    frames: Sequence[TrainFrame],
    *,
    iters: int,
    batch_size: int = 4,
    lr: float = 3e-3,
    seed: int = 0,
    checkpoint: str | os.PathLike | None = None,
    resume: bool = False,
    ckpt_every: int = 100,
    max_minutes: float = 0.0,
    progress: str | None = None,
) -> TrainResult:
    """Train a detector with resumable checkpoints and an optional time budget.

    Parameters
    ----------
    config, frames : the model's config and its training frames (:func:`prepare_frames`).
    iters, batch_size, lr, seed : the schedule (:class:`Trainer`).
    checkpoint : file of the full training state, written atomically every ``ckpt_every`` steps, at the end and
        when the budget stops the run (``None``: no checkpoints).
    resume : continue from ``checkpoint`` if it exists (exactly: same batches, same schedule).
    max_minutes : stop after this much training time (counted across resumes; 0: no budget); the result is
        then ``truncated`` and the run can be resumed.
    progress : a tqdm description to show a progress bar (``None``: silent).

    Returns
    -------
    TrainResult
    """
    if ckpt_every <= 0:
        raise ValueError(f"ckpt_every: {ckpt_every} must be positive")
    trainer = Trainer(config, frames, iters=iters, batch_size=batch_size, lr=lr, seed=seed)
    ckpt = Path(checkpoint) if checkpoint is not None else None
    elapsed = 0.0
    if resume and ckpt is not None and ckpt.is_file():
        state = torch.load(ckpt, map_location="cpu", weights_only=True)
        trainer.load_state_dict(state)
        elapsed = float(state.get("elapsed_s", 0.0))

    def save() -> None:
        if ckpt is None:
            return
        state = trainer.state_dict()
        state["elapsed_s"] = elapsed
        write_atomic(ckpt, lambda f: torch.save(state, f), mode="wb")

    bar = None
    if progress is not None:
        from tqdm import tqdm

        bar = tqdm(total=trainer.iters, initial=trainer.step_count, desc=progress, unit="step")
    start = time.perf_counter() - elapsed
    truncated = False
    while not trainer.done:
        rec = trainer.step()
        elapsed = time.perf_counter() - start
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f"{rec['loss']:.3f}", hm=f"{rec['hm']:.3f}",
                            **({"vis": f"{rec['vis']:.3f}"} if "vis" in rec else {}))
        if trainer.step_count % ckpt_every == 0 or trainer.done:
            save()
        if max_minutes and elapsed > 60 * max_minutes and not trainer.done:
            truncated = True
            save()
            break
    if bar is not None:
        bar.close()
    return TrainResult(trainer.detector, trainer, truncated, elapsed)
