"""Parsing of user-facing quantities: lengths with units ("1mm", "0.5 cm", "0.002m"), lengths relative to the
skeleton's size ("0.05%"), and finite numbers. A bare number is not a length: ``1`` could mean a metre or a
millimetre, so it is refused with a suggestion (``1mm``)."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any

LENGTH_UNITS_M = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}
"""Metres per unit of the length units options accept."""


class OptionError(ValueError):
    """A value an option refuses; the message is fit for the user and names the option."""


_NUMBER = r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?"
_LENGTH = re.compile(rf"^\s*({_NUMBER})\s*(mm|cm|m|%)\s*$")


@dataclass(frozen=True)
class Length:
    """A length as the user gave it: absolute (``metres``) or relative to the skeleton's size (``share``)."""

    metres: float | None = None
    share: float | None = None

    def __str__(self) -> str:
        if self.share is not None:
            return f"{100 * self.share:g}%"
        return format_length(self.metres or 0.0)


def finite_number(raw: Any, what: str) -> float:
    """``raw`` (a number or its text) as a finite float; OptionError naming ``what`` otherwise."""
    if isinstance(raw, bool):
        raise OptionError(f"{what} takes a number, got {raw!r}")
    if isinstance(raw, (int, float)):
        value = float(raw)
    elif isinstance(raw, str):
        try:
            value = float(raw.strip())
        except ValueError:
            raise OptionError(f"{what} takes a number, got {raw!r}") from None
    else:
        raise OptionError(f"{what} takes a number, got {type(raw).__name__}")
    if not math.isfinite(value):
        raise OptionError(f"{what} must be a finite number, got {raw!r}")
    return value


def parse_length(raw: Any, what: str = "a length", relative: bool = True) -> Length:
    """A :class:`Length` from ``"1mm"``, ``"0.5 cm"``, ``"0.002m"`` or (when ``relative``) ``"0.05%"``.

    A bare number (``1``, ``"1"``) is refused: it would silently mean metres. Lengths must be positive and finite.
    """
    example = "1mm, 0.5cm, 0.002m" + (" or 0.05% of the skeleton's size" if relative else "")
    if isinstance(raw, bool) or not isinstance(raw, (str, int, float)):
        raise OptionError(f"{what} takes a length with a unit ({example}), got {raw!r}")
    text = str(raw)
    m = _LENGTH.match(text)
    if not m:
        try:
            float(text)
        except ValueError:
            raise OptionError(f"{what}: not a length: {text!r} (use e.g. {example})") from None
        raise OptionError(f"{what}: {text!r} has no unit; write e.g. {text.strip()}mm (or cm, m)")
    value, unit = float(m.group(1)), m.group(2)
    if unit == "%" and not relative:
        raise OptionError(f"{what} takes an absolute length ({example}), got {text!r}")
    if not (math.isfinite(value) and value > 0):
        raise OptionError(f"{what} must be a positive, finite length, got {text!r}")
    if unit == "%":
        return Length(share=value / 100.0)
    return Length(metres=value * LENGTH_UNITS_M[unit])


def format_length(metres: float) -> str:
    """A length for humans: millimetres below 1 m, with 3 significant digits."""
    if metres < 1.0:
        return f"{metres * 1e3:.3g} mm"
    return f"{metres:.3g} m"


def parse_length_m(raw: Any, what: str = "a length") -> float:
    """An absolute length in metres from ``"1mm"``, ``"0.5cm"``, ``"0.002m"`` (no bare numbers, no ``%``)."""
    return float(parse_length(raw, what, relative=False).metres or 0.0)
