"""simvis's top-level packages and the user's folders that can shadow them.

simvis installs three top-level packages side by side: ``simvis``, ``envs`` and ``agents``. The last two have
generic names: a folder ``envs/`` or ``agents/`` (with an ``__init__.py``), or a module ``envs.py``, in the folder
a user runs Python from comes first on ``sys.path`` and hides simvis's own. Then ``gym.make("simvis/...")``
fails with ``NamespaceNotFound`` (simvis's ``envs`` never registered its ids), or ``agents`` mixes the user's
modules with simvis's. :func:`shadowing` says so in one line; ``agents`` refuses to import over a foreign
``envs``, and ``envs`` warns when it registers its ids while a foreign ``agents`` hides simvis's.

Examples
--------
>>> shadowing("envs") is None   # from a clone or an install: simvis's own envs
True
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path

__all__ = ["SIBLINGS", "ShadowedPackageWarning", "own_location", "shadowing", "refuse_shadowed", "warn_if_shadowed"]

#: simvis's top-level packages besides ``simvis`` itself, installed beside it.
SIBLINGS = ("envs", "agents")


class ShadowedPackageWarning(UserWarning):
    """A user's module or folder hides one of simvis's top-level packages."""


def own_location(name: str) -> Path:
    """Where simvis's own top-level package ``name`` is: beside ``simvis`` (in the clone or site-packages)."""
    return Path(__file__).resolve().parent.parent / name


def _location(name: str, path: Sequence[str] | None) -> Path | None:
    module = sys.modules.get(name) if path is None else None
    if module is not None:
        where = getattr(module, "__file__", None) or next(iter(getattr(module, "__path__", []) or []), None)
    else:
        try:
            spec = (importlib.util.find_spec(name) if path is None
                    else importlib.machinery.PathFinder.find_spec(name, list(path)))
        except (ImportError, ValueError):
            return None
        if spec is None:
            return None
        where = spec.origin if spec.origin not in (None, "namespace", "built-in", "frozen") else None
        where = where or next(iter(spec.submodule_search_locations or []), None)
    return Path(where).resolve() if where else None


def shadowing(name: str, path: Sequence[str] | None = None) -> str | None:
    """One line naming the file that hides simvis's own top-level package ``name`` (``"envs"`` or ``"agents"``),
    and what to rename; None where ``name`` resolves to simvis's own (or to nothing at all).

    ``path``: the folders to search instead of the running interpreter's ``sys.path`` (and its imported modules).
    """
    if name not in SIBLINGS:
        raise ValueError(f"shadowing: {name!r} is not one of simvis's top-level packages {SIBLINGS}")
    where = _location(name, path)
    if where is None:
        return None
    own = own_location(name).resolve()
    found_pkg = where.parent if where.name == "__init__.py" else where
    if found_pkg == own:
        return None
    kind = "folder" if where.name == "__init__.py" or where.is_dir() else "module"
    rename = f"{found_pkg.parent / ('my_' + found_pkg.name)}" if kind == "folder" else \
        f"{where.with_name('my_' + where.name)}"
    return (f"simvis: {where} shadows simvis's own '{name}' package ({own}); rename your {kind} "
            f"(e.g. to {rename}) or run Python from another folder")


def refuse_shadowed(name: str) -> None:
    """``ImportError`` (the one line of :func:`shadowing`) where ``name`` is not simvis's own package."""
    line = shadowing(name)
    if line:
        raise ImportError(line)


def warn_if_shadowed(name: str) -> None:
    """A :class:`ShadowedPackageWarning` (the one line of :func:`shadowing`) where ``name`` is not simvis's own."""
    line = shadowing(name)
    if line:
        warnings.warn(line, ShadowedPackageWarning, stacklevel=3)
