"""Step 6: reconstruction as in the paper, and its error.

The paper rebuilds each motion graph with a natural spline through the kept keys (LightWave's default
interpolation for its keys); here scipy ``CubicSpline(bc_type="natural")`` through the kept frames of every
graph, over the key times, evaluated at every original frame. The error is the absolute difference from the
original graph in graph units: degrees for H/P/B.

This is the paper's Euler-curve error. It is not the playback error of a USD or glTF file, whose players slerp
quaternions between the kept keys (notes section 10); measure that with ``kfusd.metric`` / ``kfusd.interpolate``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline


@dataclass(frozen=True)
class ReconstructionError:
    """Absolute error of the rebuilt graphs at every original frame, graph units (degrees)."""

    max_per_graph: np.ndarray
    """(C,) largest error of each graph."""
    mean_per_graph: np.ndarray
    """(C,) mean error of each graph over all frames."""

    @property
    def max(self) -> float:
        """Largest error over all graphs and frames."""
        return float(self.max_per_graph.max()) if self.max_per_graph.size else 0.0

    @property
    def mean(self) -> float:
        """Mean error over all graphs and frames."""
        return float(self.mean_per_graph.mean()) if self.mean_per_graph.size else 0.0


def reconstruct(graphs: np.ndarray, keys: np.ndarray, x: np.ndarray | None = None) -> np.ndarray:
    """The graphs (N, C) rebuilt by a natural cubic spline through ``graphs[keys]`` at the times ``x[keys]``,
    evaluated at every frame time ``x`` (seconds; default 0, 1, 2, ...). ``keys``: sorted frame indices."""
    g = np.asarray(graphs, dtype=np.float64)
    squeeze = g.ndim == 1
    if squeeze:
        g = g[:, None]
    n = g.shape[0]
    x = np.arange(n, dtype=np.float64) if x is None else np.asarray(x, dtype=np.float64).reshape(-1)
    k = np.asarray(keys, dtype=np.int64).reshape(-1)
    if len(k) == 0:
        raise ValueError("reconstruction needs at least one key")
    if np.any(np.diff(k) <= 0):
        raise ValueError("keys must be sorted and unique")
    if len(k) == 1:
        out = np.repeat(g[k], n, axis=0)
    elif len(k) == 2:  # the natural spline through two points is their line
        u = ((x - x[k[0]]) / (x[k[1]] - x[k[0]]))[:, None]
        out = g[k[0]] + u * (g[k[1]] - g[k[0]])
    else:
        out = CubicSpline(x[k], g[k], bc_type="natural")(x)
    return out[:, 0] if squeeze else out


def reconstruction_error(graphs: np.ndarray, keys: np.ndarray, x: np.ndarray | None = None) -> ReconstructionError:
    """Max and mean absolute error (graph units) of :func:`reconstruct` against the original ``graphs``."""
    g = np.asarray(graphs, dtype=np.float64)
    if g.ndim == 1:
        g = g[:, None]
    err = np.abs(reconstruct(g, keys, x) - g)
    return ReconstructionError(err.max(axis=0), err.mean(axis=0))
