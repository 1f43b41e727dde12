"""The check every parameter dataclass of the agents makes of its number fields, with one wording of the error.

A field is a finite number (an ``int`` or ``float``, never a ``bool``) and at least 0; a *positive* field (one
that divides or sets a scale) is above 0, a *signed* one may be any finite number, an *optional* one may also be
None. The error names the class, the field and the value in one line.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import fields

__all__ = ["check_number", "check_number_fields"]


def check_number(owner: str, name: str, value, low: float | None = 0.0, low_open: bool = False) -> None:
    """``ValueError`` naming ``owner.name`` unless ``value`` is a finite number ``>= low`` (``> low`` with
    ``low_open``; ``low=None``: any finite number).

    >>> check_number("P", "gain", 2.0)
    >>> check_number("P", "gain", 0, low_open=True)
    Traceback (most recent call last):
    ...
    ValueError: P.gain must be > 0, got 0
    >>> check_number("P", "gain", True)
    Traceback (most recent call last):
    ...
    ValueError: P.gain must be a finite number, got True
    """
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{owner}.{name} must be a finite number, got {value!r}")
    if low is not None and (value < low or (low_open and value == low)):
        raise ValueError(f"{owner}.{name} must be {'>' if low_open else '>='} {low:g}, got {value!r}")


def check_number_fields(params, positive: Iterable[str] = (), signed: Iterable[str] = (),
                        optional: Iterable[str] = (), skip: Iterable[str] = ()) -> None:
    """:func:`check_number` on every field of the dataclass ``params`` (its class's name as the owner): ``> 0``
    for the ``positive`` fields, any finite number for the ``signed`` ones, ``>= 0`` for the rest; ``optional``
    fields may be None; ``skip``: fields the class checks itself.

    >>> from dataclasses import dataclass
    >>> @dataclass
    ... class P:
    ...     rate: float = 1.0
    ...     offset: float = -2.0
    ...     cap: float | None = None
    >>> check_number_fields(P(), positive=("rate",), signed=("offset",), optional=("cap",))
    >>> check_number_fields(P(rate=0.0), positive=("rate",), signed=("offset",), optional=("cap",))
    Traceback (most recent call last):
    ...
    ValueError: P.rate must be > 0, got 0.0
    """
    positive, signed, optional, skip = set(positive), set(signed), set(optional), set(skip)
    owner = type(params).__name__
    for f in fields(params):
        value = getattr(params, f.name)
        if f.name in skip or (value is None and f.name in optional):
            continue
        check_number(owner, f.name, value, None if f.name in signed else 0.0, f.name in positive)
