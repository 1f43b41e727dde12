"""Output safety for the command lines: check an output before any work, refuse to overwrite, keep finished work.

Standard library only (a core module). Every script and CLI of simvis uses these, so that

* an output that cannot be written fails in one line *before* work starts (:func:`check_output_dir`,
  :func:`check_output_file`);
* a non-empty results folder is never overwritten by default (:func:`refuse_non_empty`);
* finished work is appended atomically in chunks and survives a crash or Ctrl-C (:func:`append_chunk`,
  :func:`read_chunks`);
* leftovers of a killed atomic write are removed (:func:`clean_stale_tmp`);
* Ctrl-C gives one line wherever it lands, even where a library wrapped the ``KeyboardInterrupt`` in another
  exception (:func:`interrupted`, :func:`run_main`);
* worker processes exit when their parent dies (:func:`exit_with_parent`).

>>> import tempfile, pathlib
>>> d = pathlib.Path(tempfile.mkdtemp()) / "out"
>>> check_output_dir(d) == d, is_empty_dir(d)
(True, True)
>>> append_chunk(d / "rows.jsonl", [{"a": 1}, {"a": 2}]); read_chunks(d / "rows.jsonl")
[{'a': 1}, {'a': 2}]
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

__all__ = [
    "HelpFormatter", "OutputError", "append_chunk", "check_output_dir", "check_output_file",
    "check_outputs_or_exit", "clean_stale_tmp", "int_at_least", "json_object", "exit_with_parent", "interrupted", "is_empty_dir", "read_chunks",
    "read_text_file", "refuse_non_empty", "run_main", "timestamped",
]


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """The ``--help`` of every simvis command line: the description as written, and each option's default."""


def int_at_least(low: int, flag: str = "the value") -> Callable[[str], int]:
    """An argparse ``type``: an integer >= ``low``, else argparse's one line naming ``flag`` and the value.

    >>> int_at_least(1, "--episodes")("-1")
    Traceback (most recent call last):
    ...
    argparse.ArgumentTypeError: --episodes must be an integer >= 1, got -1
    """
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag} must be an integer >= {low}, got {text!r}") from None
        if v < low:
            raise argparse.ArgumentTypeError(f"{flag} must be an integer >= {low}, got {v}")
        return v

    return parse


def json_object(flag: str, what: str = "keys") -> Callable[[str], dict]:
    """An argparse ``type``: a JSON object (a dict), else argparse's one line naming ``flag``, why and the text.

    >>> json_object("--config", "env config keys")('{"perception": "oracle"}')
    {'perception': 'oracle'}
    >>> json_object("--config", "env config keys")("[1]")
    Traceback (most recent call last):
    ...
    argparse.ArgumentTypeError: --config: expected a JSON object of env config keys, got '[1]'
    >>> json_object("--config")("{bad")
    Traceback (most recent call last):
    ...
    argparse.ArgumentTypeError: --config: not JSON (Expecting property name enclosed in double quotes at column 2): '{bad'
    """
    def parse(text: str) -> dict:
        try:
            value = json.loads(text)
        except json.JSONDecodeError as e:
            raise argparse.ArgumentTypeError(f"{flag}: not JSON ({e.msg} at column {e.colno}): {text!r}") from None
        if not isinstance(value, dict):
            raise argparse.ArgumentTypeError(f"{flag}: expected a JSON object of {what}, got {text!r}")
        return value

    return parse


class OutputError(ValueError):
    """An output that cannot or must not be written; the message is one line naming the path and the way out."""


def _probe(folder: Path) -> None:
    """Write and delete a small file in ``folder``: the only sure test that it is writable (``os.access`` lies
    under /proc, on read-only mounts and for root)."""
    probe = folder / f".simvis-write-test-{os.getpid()}.tmp"
    try:
        with open(probe, "w") as f:
            f.write("x")
    except OSError as e:
        raise OutputError(f"{folder}: cannot write there ({e.strerror or e})") from None
    finally:
        try:
            probe.unlink()
        except OSError:
            pass


def _writable_folder(folder: Path, cannot_create: str) -> None:
    """Create ``folder`` (and its parents) if missing, then check that it is writable; a folder that cannot be
    created is :class:`OutputError` ``"<cannot_create> (<why>)"``."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutputError(f"{cannot_create} ({e.strerror or e})") from None
    _probe(folder)


def check_output_dir(path: str | os.PathLike, *, create: bool = True) -> Path:
    """The output folder ``path``, created if missing (``create``) and checked writable, before any work.

    Raises :class:`OutputError` (one line) where ``path`` is a file, or cannot be created or written.

    >>> check_output_dir("/proc/simvis-x")
    Traceback (most recent call last):
    ...
    simvis.outputs.OutputError: /proc/simvis-x: cannot create the output folder (No such file or directory)
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputError(f"{path}: is a file, not a folder; pass a folder for the outputs")
    if not path.exists() and not create:
        raise OutputError(f"{path}: no such folder")
    _writable_folder(path, f"{path}: cannot create the output folder")
    return path


def check_output_file(path: str | os.PathLike, *, suffixes: Iterable[str] | None = None) -> Path:
    """The output file ``path``, checked before any work: not a folder, an allowed suffix, a writable parent
    (created if missing). Raises :class:`OutputError` (one line).

    >>> check_output_file("/tmp", suffixes=(".csv",))
    Traceback (most recent call last):
    ...
    simvis.outputs.OutputError: /tmp: is a folder; pass a file name ending in .csv
    """
    path = Path(path)
    allowed = tuple(suffixes or ())
    if path.is_dir():
        raise OutputError(f"{path}: is a folder; pass a file name" + (f" ending in {'/'.join(allowed)}" if allowed
                                                                        else ""))
    if allowed and path.suffix.lower() not in allowed:
        raise OutputError(f"{path}: the output must end in {'/'.join(allowed)}, not {path.suffix or '(none)'!r}")
    parent = path.parent
    if parent.exists() and not parent.is_dir():
        raise OutputError(f"{path}: {parent} is a file, not a folder")
    _writable_folder(parent, f"{path}: cannot create its folder {parent}")
    if path.exists() and not os.access(path, os.W_OK):
        raise OutputError(f"{path}: exists and is not writable")
    return path


def check_outputs_or_exit(parser: argparse.ArgumentParser, files: Iterable[Any] = (), dirs: Iterable[Any] = ()) -> None:
    """Check a command line's output files and folders (None or "" skipped) before any work; a bad one is
    ``parser.error``'s one line (exit 2)."""
    try:
        for f in files:
            if f:
                check_output_file(f)
        for d in dirs:
            if d:
                check_output_dir(d)
    except OutputError as e:
        parser.error(str(e))


def _is_content(name: str) -> bool:
    """Whether a file named ``name`` in an output folder is a result: not a stale ``*.tmp`` write, and not a run
    script (``*.sh``: the ``evaluate.sh`` / ``train.sh`` that sit in a results folder to say how it is made, written
    before the run and never by it)."""
    return not name.endswith((".tmp", ".sh"))


def is_empty_dir(path: str | os.PathLike) -> bool:
    """True where ``path`` is missing or a folder with nothing in it but stale ``*.tmp`` files and run scripts
    (``*.sh``).

    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp()); _ = (d / "train.sh").write_text("#!/bin/bash")
    >>> is_empty_dir(d), (d / "metrics.json").write_text("{}") and is_empty_dir(d)
    (True, False)
    """
    path = Path(path)
    if not path.exists():
        return True
    return path.is_dir() and not any(_is_content(p.name) for p in path.iterdir())


def refuse_non_empty(path: str | os.PathLike, *, allowed: bool, hint: str) -> None:
    """Raise :class:`OutputError` where ``path`` is a non-empty folder and no flag allows writing into it.

    ``allowed``: the caller's flags allow it (e.g. ``--force``, or ``--add-to`` naming it); ``hint``: the flags to
    name in the message, e.g. ``"pass --add-to OUT to merge with it, or --force to overwrite it"``.

    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp()); _ = (d / "episodes.csv").write_text("x")
    >>> refuse_non_empty(d, allowed=False, hint="pass --force to overwrite it")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    simvis.outputs.OutputError: ... is not empty (1 file(s), e.g. episodes.csv): pass --force to overwrite it
    """
    path = Path(path)
    if allowed or is_empty_dir(path):
        return
    names = sorted(p.name for p in path.iterdir() if _is_content(p.name))
    raise OutputError(f"{path} is not empty ({len(names)} file(s), e.g. {names[0]}): {hint}")


def timestamped(parent: str | os.PathLike) -> Path:
    """A fresh folder name ``parent/<UTC time>`` (``20261223-170512``; a suffix where it exists): the default
    output of a command, which is never a committed results folder and never overwrites an earlier run."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    path = Path(parent) / stamp
    k = 1
    while path.exists():
        k += 1
        path = Path(parent) / f"{stamp}-{k}"
    return path


def clean_stale_tmp(folder: str | os.PathLike, pattern: str = "*.tmp", older_than_s: float = 0.0) -> list[Path]:
    """Remove the temporary files a killed atomic write left in ``folder`` (``*.tmp``, not recursive) that are at
    least ``older_than_s`` old; returns what was removed. A missing folder has none."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    now = time.time()
    removed = []
    for p in folder.glob(pattern):
        try:
            if p.is_file() and now - p.stat().st_mtime >= older_than_s:
                p.unlink()
                removed.append(p)
        except OSError:
            pass  # another process's file, gone or not ours to remove
    return removed


def append_chunk(path: str | os.PathLike, rows: list[dict[str, Any]]) -> None:
    """Append ``rows`` to the journal ``path`` as ONE line, in one ``write`` and ``fsync``: a crash leaves either
    the whole chunk or a torn last line that :func:`read_chunks` drops, never part of a chunk."""
    data = (json.dumps({"rows": rows}, default=_plain, allow_nan=True) + "\n").encode()
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        view = memoryview(data)
        while view:  # a regular file takes it in one write; a short write goes on where it stopped
            view = view[os.write(fd, view):]
        os.fsync(fd)
    finally:
        os.close(fd)


def read_chunks(path: str | os.PathLike) -> list[dict[str, Any]]:
    """The rows of every complete chunk of the journal ``path`` ([] where it does not exist); a torn last line
    (a crash while appending) is dropped, a broken line elsewhere raises :class:`OutputError` naming the line."""
    path = Path(path)
    if not path.exists():
        return []
    rows: list[dict[str, Any]] = []
    with open(path, "rb") as f:
        lines = f.read().split(b"\n")
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            rows += json.loads(line)["rows"]
        except (ValueError, KeyError, TypeError):
            if i == len(lines) - 1:  # no newline after it: the write was cut off
                break
            raise OutputError(f"{path}:{i + 1}: not a chunk of rows (the journal is damaged; move it away)") from None
    return rows


def _plain(x: Any) -> Any:
    if hasattr(x, "item"):  # numpy scalars, without importing numpy
        return x.item()
    if hasattr(x, "tolist"):
        return x.tolist()
    if isinstance(x, os.PathLike):
        return os.fspath(x)
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def read_text_file(path: str | os.PathLike, what: str = "file") -> str:
    """The UTF-8 text of ``path``; a missing, binary or undecodable file raises ``ValueError`` naming the path.

    >>> import tempfile
    >>> f = tempfile.NamedTemporaryFile(suffix=".json", delete=False); _ = f.write(b"\\xff\\x00"); f.close()
    >>> read_text_file(f.name, "config")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    ValueError: ...json: not a text file (config): byte 0xff at offset 0 is not UTF-8
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise ValueError(f"{path}: cannot read the {what} ({e.strerror or e})") from None
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not a text file ({what}): byte 0x{raw[e.start]:02x} at offset {e.start} is not "
                         "UTF-8") from None


def interrupted(exc: BaseException | None) -> KeyboardInterrupt | None:
    """The ``KeyboardInterrupt`` at the root of ``exc``'s chain (``__cause__`` / ``__context__``), or None.

    A Ctrl-C that lands inside a C extension or an import (numba loading its cache, pickle) often surfaces as
    another exception, e.g. ``SystemError: _numba_unpickle returned a result with an exception set``, whose
    context is the interrupt.

    >>> try:
    ...     try:
    ...         raise KeyboardInterrupt
    ...     except KeyboardInterrupt:
    ...         raise SystemError("_numba_unpickle returned a result with an exception set")
    ... except SystemError as e:
    ...     type(interrupted(e)).__name__
    'KeyboardInterrupt'
    >>> interrupted(ValueError("bad")) is None
    True
    """
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return exc
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return None


def install_interrupt_handler() -> None:
    """Ctrl-C raises ``KeyboardInterrupt`` (even where a background shell set SIGINT to ignored), and SIGTERM
    does the same, so both stop with what is finished kept."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.default_int_handler)


def run_main(main: Callable[[], Any] | str, prog: str, interrupt_message: str | Callable[[], str] = "interrupted",
             argv: list[str] | None = None) -> None:
    """Run a command line's ``main`` and exit: its return value is the exit code (not an int: 0), a ``ValueError``
    is one line ``prog: message`` (exit 2), and a Ctrl-C anywhere -- in an import, in numba, wrapped in another
    exception -- is one line (exit 130): ``interrupt_message`` (or what it returns, called then).

    ``main``: a callable, called with ``argv`` where given; or ``"package.module:function"``, imported inside the
    guard, so that a Ctrl-C during the heavy imports is one line too.
    """
    install_interrupt_handler()
    # the library logs to the "simvis" logger tree and never prints: a script shows its warnings on stderr
    logging.basicConfig(format="%(message)s")
    try:
        if isinstance(main, str):
            import importlib

            module, _, name = main.partition(":")
            main = getattr(importlib.import_module(module), name or "main")
        code = main() if argv is None else main(argv)
    except SystemExit:
        raise
    except BaseException as e:  # noqa: BLE001 - the interrupt's chain is reported as one line
        if interrupted(e) is not None:
            msg = interrupt_message() if callable(interrupt_message) else interrupt_message
            print(msg, file=sys.stderr, flush=True)
            raise SystemExit(130) from None
        if isinstance(e, ValueError):
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            print(f"{prog}: {first}", file=sys.stderr, flush=True)
            raise SystemExit(2) from None
        raise
    raise SystemExit(code if isinstance(code, int) else 0)


def exit_with_parent(poll_s: float = 1.0) -> None:
    """Make this (worker) process exit when its parent dies, e.g. by ``kill -9``: SIGTERM on the parent's death
    (Linux ``prctl(PR_SET_PDEATHSIG)``), and everywhere a daemon thread that polls the parent's pid. Also ignores
    SIGINT here: a Ctrl-C is the parent's to handle (it stops the workers), not a traceback from every worker.

    Call it in a pool's ``initializer``.
    """
    import multiprocessing

    spawner = multiprocessing.parent_process()  # the real parent, even if it died before this initializer ran
    parent = spawner.pid if spawner is not None and spawner.pid else os.getppid()
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG = 1
        except (OSError, AttributeError):
            pass  # the polling thread below still does it

    def watch() -> None:
        while True:
            if os.getppid() != parent:  # re-parented: the parent is gone
                os._exit(1)
            time.sleep(poll_s)

    threading.Thread(target=watch, name="simvis-exit-with-parent", daemon=True).start()
