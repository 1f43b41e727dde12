"""Record one episode of a simvis env to a GIF (imageio) or an MP4 (needs imageio-ffmpeg).

Vehicles are coloured by visibility (red 0 -> blue 1), hidden ones drawn as outlines, occluders brown, the
occluded area shaded (see ``envs.render``); a caption bar above the scene gives the env, seed and step, the
legend sits below the scene (never over the ego), and the last frame of an episode that ended early says why
(``envs.video``). The ego drives IDLE by default, or a seeded random policy.

    python scripts/record_video.py [--env simvis/intersection-v0] [--seed 0] [--steps 40] [--policy idle]
                                   [--config '{"perception": "oracle"}'] [--out runs/video/episode.gif]

The format follows ``--out``'s suffix (.gif or .mp4; .mp4 falls back to .gif without imageio-ffmpeg). The
file is written atomically.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import envs
from envs.video import check_out, record, write_video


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
        raise SystemExit(f"--config: expected a JSON object, got {args.config!r}")
    check_out(args.out)
    frames, ended = record(args.env, args.seed, args.steps, args.policy, args.config)
    if ended:
        print(f"episode ended early: {ended}")
    out = write_video(frames, args.out, args.fps)
    print(f"wrote {out} ({len(frames)} frames)")
    return out


if __name__ == "__main__":
    main()
