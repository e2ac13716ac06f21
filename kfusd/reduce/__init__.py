"""Reduction methods that keep a subset of a clip's keys (kfusd's default: :func:`reduce_bounded`)."""

from __future__ import annotations

from kfusd.reduce.bounded import BoundedResult, reduce_bounded

__all__ = ["BoundedResult", "reduce_bounded"]
