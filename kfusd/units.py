"""Parsing of user-facing quantities: lengths with units ("1mm", "0.5 cm", "0.002m") and plain numbers."""

from __future__ import annotations

import math
import re

LENGTH_UNITS_M = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}
"""Metres per unit for the length units ``--max-error`` accepts."""

_LENGTH = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(mm|cm|m)\s*$")


def parse_length(text: str | float) -> float:
    """A length in metres from "1mm", "0.5cm", "0.002 m"; a bare number is taken as metres.

    Raises ValueError with a message fit for the user on anything else, or on a non-positive length.
    """
    if isinstance(text, (int, float)):
        value = float(text)
    else:
        m = _LENGTH.match(text)
        if m:
            value = float(m.group(1)) * LENGTH_UNITS_M[m.group(2)]
        else:
            try:
                value = float(text)
            except ValueError:
                raise ValueError(f"not a length: {text!r} (use e.g. 1mm, 0.5cm, 0.002m)") from None
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"a length must be positive, got {text!r}")
    return value


def format_length(metres: float) -> str:
    """A length for humans: millimetres below 1 m, with 3 significant digits."""
    if metres < 1.0:
        return f"{metres * 1e3:.3g} mm"
    return f"{metres:.3g} m"
