"""Episodes of a simvis env as videos: frames from ``render_mode="rgb_array"``, written atomically.

Vehicles are coloured by visibility (red 0 -> blue 1), hidden ones drawn as outlines, occluders brown, the
occluded area shaded (see :mod:`envs.render`). Each frame gets a caption bar above the scene (env, seed, step)
and the legend in a strip below it, never over the scene, where it could hide the ego; the last frame of an
episode that ended early says why (a crash, with its partner, an arrival, or the env's time limit).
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

    Returns the frames ((H, W, 3) uint8 each: caption, scene, legend; :func:`compose_frame`) and why the episode
    ended before ``steps`` (None if it did not). The last frame's caption states how the recording ended.
    """
    from .render import SimvisViewer

    if steps < 1:
        raise ValueError(f"steps: expected at least 1, got {steps}")
    env = gym.make(env_id, render_mode="rgb_array", config=config)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    viewer = SimvisViewer(env.unwrapped)
    viewer.show_legend = False  # drawn below the scene by compose_frame
    env.unwrapped.viewer = viewer
    head = f"{env_id}  seed {seed}"
    frames = [compose_frame(env.render(), f"{head}  step 0 of {steps}")]
    ended = None
    for k in range(steps):
        action = IDLE if policy == "idle" else int(rng.integers(env.action_space.n))
        _, _, term, trunc, info = env.step(action % env.action_space.n)
        if term or trunc:
            ended = end_reason(k + 1, term, info)
        elif k + 1 == steps:
            caption = f"{head}  step {steps} of {steps}: the recording's --steps reached, the episode goes on"
        else:
            caption = f"{head}  step {k + 1} of {steps}"
        if ended:
            caption = f"{head}  END: {ended}"
        frames += [compose_frame(env.render(), caption, alert=bool(ended))] * frames_per_step
        if ended:
            break
    env.close()
    return frames, ended


#: Caption bar height and legend line height, pixels.
CAPTION_PX, LEGEND_LINE_PX = 22, 15


def compose_frame(scene: np.ndarray, caption: str, alert: bool = False) -> np.ndarray:
    """A video frame: ``caption`` in a bar above ``scene`` (H, W, 3), the legend of :mod:`envs.render` in a
    strip below it, in as many columns as the width allows. ``alert`` draws the caption in red (the episode's
    end)."""
    import pygame

    from .render import LEGEND

    if not pygame.font.get_init():
        pygame.font.init()
    font = pygame.font.Font(None, 18)
    h, w = scene.shape[:2]
    pad, box = 4, 10
    col_w = pad * 3 + box + max(font.size(label)[0] for label, _, _ in LEGEND)
    ncols = max(1, w // col_w)
    nrows = -(-len(LEGEND) // ncols)
    strip = pad * 2 + LEGEND_LINE_PX * nrows
    surf = pygame.Surface((w, CAPTION_PX + h + strip))
    surf.fill((255, 255, 255))
    surf.blit(pygame.surfarray.make_surface(np.ascontiguousarray(scene[..., :3]).swapaxes(0, 1)), (0, CAPTION_PX))
    color = (190, 0, 0) if alert else (0, 0, 0)
    text = caption
    while font.size(text)[0] > w - 2 * pad and len(text) > 4:  # keep the caption inside a narrow frame
        text = text[:-4] + "..."
    surf.blit(font.render(text, True, color), (pad, (CAPTION_PX - font.get_height()) // 2 + 1))
    top = CAPTION_PX + h + pad
    for k, (label, rgb, filled) in enumerate(LEGEND):
        x, y = pad + (k % ncols) * col_w, top + (k // ncols) * LEGEND_LINE_PX
        pygame.draw.rect(surf, rgb, pygame.Rect(x, y + 2, box, box), 0 if filled else 2)
        surf.blit(font.render(label, True, (0, 0, 0)), (x + box + pad, y))
    return pygame.surfarray.array3d(surf).swapaxes(0, 1).copy()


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


