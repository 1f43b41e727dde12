"""Episodes of a simvis env as videos: frames from ``render_mode="rgb_array"``, written atomically.

Vehicles are coloured by visibility (red 0 -> blue 1), hidden ones drawn as outlines, occluders brown, the
occluded area shaded, with a legend (see :mod:`envs.render`).
"""

from __future__ import annotations

import importlib.util
import os
import tempfile
from pathlib import Path

import gymnasium as gym
import imageio.v2 as imageio
import numpy as np

#: highway-env's discrete meta-action IDLE.
IDLE = 1


def record(
    env_id: str, seed: int, steps: int, policy: str, config: dict, frames_per_step: int = 1
) -> tuple[list, str | None]:
    """Run one episode with ``render_mode="rgb_array"``.

    Returns the frames ((H, W, 3) uint8 each) and why the episode ended before ``steps`` (None if it did not).
    """
    env = gym.make(env_id, render_mode="rgb_array", config=config)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    frames = [env.render()]
    ended = None
    for k in range(steps):
        action = IDLE if policy == "idle" else int(rng.integers(env.action_space.n))
        _, _, term, trunc, info = env.step(action % env.action_space.n)
        frames += [env.render()] * frames_per_step
        if term or trunc:
            ended = end_reason(k + 1, term, info)
            break
    env.close()
    return frames, ended


def end_reason(step: int, terminated: bool, info: dict) -> str:
    """A one-line reason for an episode that stopped early."""
    if info.get("crashed"):
        partner = info.get("collision_id", -1)
        return f"the ego crashed at step {step}" + (f" (into object {partner})" if partner >= 0 else "")
    if info.get("arrived") or info.get("rewards", {}).get("arrived_reward"):
        return f"the ego arrived at step {step}"
    return f"the env {'terminated' if terminated else 'truncated'} at step {step} (its duration or goal)"


def check_out(out: Path) -> Path:
    """Refuse an output path the writer could not use, before any simulation runs."""
    out = Path(out)
    if out.suffix.lower() not in (".gif", ".mp4"):
        raise SystemExit(f"--out: expected a .gif or .mp4 path, got {str(out)!r}")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SystemExit(f"--out: cannot create the folder of {str(out)!r}: {exc.strerror}") from None
    if not os.access(out.parent, os.W_OK):
        raise SystemExit(f"--out: the folder of {str(out)!r} is not writable")
    if out.is_dir():
        raise SystemExit(f"--out: {str(out)!r} is a directory")
    return out


def write_video(frames: list, out: Path, fps: float) -> Path:
    """Write frames to ``out`` atomically: MP4 if asked and imageio-ffmpeg is installed, else GIF."""
    out = Path(out)
    if out.suffix.lower() == ".mp4" and importlib.util.find_spec("imageio_ffmpeg") is None:
        out = out.with_suffix(".gif")
        print("imageio-ffmpeg is not installed: writing a GIF instead")
    if out.suffix.lower() not in (".gif", ".mp4"):
        raise ValueError(f"--out: expected a .gif or .mp4 path, got {out}")
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.stem}.", suffix=out.suffix)
    os.close(fd)
    try:
        if out.suffix.lower() == ".gif":
            imageio.mimsave(tmp, frames, format="GIF", duration=1000.0 / fps, loop=0)
        else:
            imageio.mimsave(tmp, frames, format="FFMPEG", fps=fps, macro_block_size=1)
        os.chmod(tmp, 0o644)
        os.replace(tmp, out)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return out


