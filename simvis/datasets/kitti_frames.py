"""The KITTI object layout: ``<root>/training/label_2/<frame>.txt`` and ``<root>/training/calib/<frame>.txt``
(``root`` may also be the ``training`` folder itself); frame ids and their files."""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["file_line", "frame_ids", "label_paths"]


def file_line(path: os.PathLike | str, line: int | None) -> str:
    """Where a message points: ``"<path>, line <line>"``, or the path alone.

    >>> file_line("calib/000000.txt", 3)
    'calib/000000.txt, line 3'
    """
    return f"{path}" if line is None else f"{path}, line {line}"


def _split_dir(root: str | os.PathLike) -> Path:
    r = Path(root)
    if (r / "label_2").is_dir():
        return r
    if (r / "training" / "label_2").is_dir():
        return r / "training"
    raise ValueError(f"{r}: no label_2 folder here or in {r / 'training'} (the KITTI object layout)")


def frame_ids(root: str | os.PathLike) -> list[str]:
    """The frame ids (label file stems) of a KITTI root, sorted; ``ValueError`` if a frame has no calib."""
    split = _split_dir(root)
    ids = sorted(p.stem for p in (split / "label_2").glob("*.txt"))
    missing = [i for i in ids if not (split / "calib" / f"{i}.txt").is_file()]
    if missing:
        raise ValueError(f"{split / 'calib'}: no calibration for frame(s) {missing[:5]}{' ...' if len(missing) > 5 else ''}")
    return ids


def label_paths(root: str | os.PathLike, frame: str) -> tuple[Path, Path]:
    """``(label_2 path, calib path)`` of one frame of a KITTI root."""
    split = _split_dir(root)
    return split / "label_2" / f"{frame}.txt", split / "calib" / f"{frame}.txt"
