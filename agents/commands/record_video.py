"""Record one episode of a simvis env to a GIF (imageio) or an MP4 (needs imageio-ffmpeg).

Vehicles are coloured by visibility (red 0 -> blue 1), hidden ones drawn as outlines, occluders brown, the
occluded area shaded (see ``envs.render``); a caption bar above the scene gives the env, seed and step, the
legend sits below the scene (never over the ego), and the last frame of an episode that ended early says why
(``envs.video``). The ego drives IDLE by default, or a seeded random policy.

    simvis record-video [--env simvis/intersection-v0] [--seed 0] [--steps 40] [--policy idle]
                        [--config '{"perception": "oracle"}'] [--out runs/video/episode.gif]

The format follows ``--out``'s suffix (.gif or .mp4; .mp4 falls back to .gif without imageio-ffmpeg). The
file is written atomically. Bad values (``--steps 0``, a ``--config`` key or perception mode the env does not
know, an ``--out`` that cannot be written) are one line, before anything is simulated.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from simvis.outputs import HelpFormatter, int_at_least, json_object


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--fps must be a positive number, got {text!r}") from None
    if not v > 0 or v == float("inf"):
        raise argparse.ArgumentTypeError(f"--fps must be a positive number, got {text}")
    return v


def parser() -> argparse.ArgumentParser:
    import envs

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--env", default="simvis/highway-fast-v0", choices=list(envs.ENV_IDS), metavar="ENV_ID",
                    help="the simvis env id to record")
    ap.add_argument("--seed", type=int, default=0, help="the episode's reset seed (and the random policy's)")
    ap.add_argument("--steps", type=int_at_least(1, "--steps"), default=40,
                    help="policy steps to record (fewer if the episode ends)")
    ap.add_argument("--policy", choices=["idle", "random"], default="idle", help="what the ego does")
    ap.add_argument("--config", type=json_object("--config", "env config keys"), default={},
                    help="JSON object of env config keys, e.g. '{\"perception\": \"oracle\"}'")
    ap.add_argument("--fps", type=_positive_float, default=2.0, help="frames per second of the video")
    ap.add_argument("--out", type=Path, default=Path("runs/video/episode.gif"),
                    help="the video file, .gif or .mp4 (an existing file is replaced)")
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = parser()
    args = ap.parse_args(argv)
    from envs.video import check_out, record, write_video

    check_out(args.out)  # before anything is simulated: a bad suffix or folder is one line

    frames, ended = record(args.env, args.seed, args.steps, args.policy, args.config)  # a bad key: ValueError
    if ended:
        print(f"episode ended early: {ended}")
    out = write_video(frames, args.out, args.fps)
    print(f"wrote {out} ({len(frames)} frames)")
    return 0
