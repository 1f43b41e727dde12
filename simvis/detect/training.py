"""Training loop pieces: batches from in-memory frames, one optimisation step, resumable state."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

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

    @torch.no_grad()
    def evaluate_loss(self, frames: Sequence[TrainFrame]) -> float:
        """Mean total loss on ``frames`` without augmentation, model in eval mode."""
        model = self.detector.model
        model.eval()
        losses = []
        for i in range(0, len(frames), self.batch_size):
            clouds, targets = make_batch(frames[i : i + self.batch_size], self.config, None)
            losses.append(float(detection_loss(model(clouds), targets, self.config)[0]))
        return float(np.mean(losses))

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
