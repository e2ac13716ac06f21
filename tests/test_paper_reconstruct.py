"""Paper method: natural-spline reconstruction through the kept keys, error in degrees at every frame."""

from __future__ import annotations

import numpy as np
import pytest

from kfusd.paper.reconstruct import reconstruct, reconstruction_error


def test_all_keys_rebuild_the_graph_exactly():
    x = np.arange(30) / 30.0
    g = np.stack([np.sin(5 * x) * 40, x**3 * 10, np.cos(3 * x) * 20], axis=1)
    assert np.allclose(reconstruct(g, np.arange(30), x), g, atol=1e-9)
    err = reconstruction_error(g, np.arange(30), x)
    assert err.max < 1e-9


def test_a_line_from_its_ends_and_a_curve_with_error_between_keys():
    x = np.arange(21, dtype=float)
    line = 2.0 * x - 7.0
    assert np.allclose(reconstruct(line, np.array([0, 20]), x), line)
    parabola = (x - 10.0) ** 2
    keys = np.array([0, 10, 20])
    rebuilt = reconstruct(parabola, keys, x)
    assert np.allclose(rebuilt[keys], parabola[keys])
    err = reconstruction_error(parabola, keys, x)
    # natural ends (zero curvature) cannot follow a parabola: a real, located error
    assert err.max > 1.0
    assert err.max == pytest.approx(np.abs(rebuilt - parabola).max())
    assert err.mean == pytest.approx(np.abs(rebuilt - parabola).mean())


def test_per_graph_figures():
    x = np.arange(11, dtype=float)
    g = np.stack([np.zeros(11), (x - 5.0) ** 2], axis=1)
    err = reconstruction_error(g, np.array([0, 5, 10]), x)
    assert err.max_per_graph[0] == 0.0 and err.max_per_graph[1] > 0.5
    assert err.max == err.max_per_graph[1]
    assert err.mean == pytest.approx(err.mean_per_graph.mean())


def test_keys_must_be_sorted():
    with pytest.raises(ValueError):
        reconstruct(np.zeros(5), np.array([3, 1]))
