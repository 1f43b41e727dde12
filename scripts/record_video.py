"""Record one episode of a simvis env to a GIF (imageio) or an MP4 (needs imageio-ffmpeg).

Vehicles are coloured by visibility (red 0 -> blue 1), hidden ones drawn as outlines, occluders brown, the
occluded area shaded (see ``envs.render``). The ego drives IDLE by default, or a seeded random policy.

    python scripts/record_video.py [--env simvis/intersection-v0] [--seed 0] [--steps 40] [--policy idle]
                                   [--config '{"perception": "oracle"}'] [--out runs/video/episode.gif]

The format follows ``--out``'s suffix (.gif or .mp4; .mp4 falls back to .gif without imageio-ffmpeg). The
file is written atomically.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import tempfile
from pathlib import Path

import gymnasium as gym
import imageio.v2 as imageio
import numpy as np

import envs

IDLE = 1


def record(env_id: str, seed: int, steps: int, policy: str, config: dict, frames_per_step: int = 1) -> list:
    """Run one episode with ``render_mode="rgb_array"``; the frames, (H, W, 3) uint8 each."""
    env = gym.make(env_id, render_mode="rgb_array", config=config)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    frames = [env.render()]
    for _ in range(steps):
        action = IDLE if policy == "idle" else int(rng.integers(env.action_space.n))
        _, _, term, trunc, _ = env.step(action % env.action_space.n)
        frames += [env.render()] * frames_per_step
        if term or trunc:
            break
    env.close()
    return frames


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


def main(argv: list[str] | None = None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", default="simvis/highway-fast-v0", choices=list(envs.ENV_IDS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--policy", choices=["idle", "random"], default="idle")
    ap.add_argument("--config", type=json.loads, default={}, help="JSON dict of config keys")
    ap.add_argument("--fps", type=float, default=2.0)
    ap.add_argument("--out", type=Path, default=Path("runs/video/episode.gif"))
    args = ap.parse_args(argv)
    if not isinstance(args.config, dict):
        raise ValueError(f"--config: expected a JSON object, got {args.config!r}")
    frames = record(args.env, args.seed, args.steps, args.policy, args.config)
    out = write_video(frames, args.out, args.fps)
    print(f"wrote {out} ({len(frames)} frames)")
    return out


if __name__ == "__main__":
    main()
