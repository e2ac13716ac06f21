"""Paper method, section 2.1: characteristic frames by natural-spline refinement, tolerance threshold * W / 2."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from kfusd.paper.isd import ISD_THRESHOLD, characteristic_frames, isd_tolerance, natural_spline
from kfusd.paper.segmentation import segment


def smooth_curve(n: int = 120, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = np.arange(n) / 30.0
    y = 40 * np.sin(2.1 * x) + 15 * np.sin(5.3 * x + 1) + rng.normal(scale=0.4, size=n)
    return x, y


def test_default_threshold_is_the_papers():
    assert ISD_THRESHOLD == 0.13
    assert isd_tolerance(100.0) == pytest.approx(6.5)


def test_spline_through_characteristic_frames_stays_within_tolerance():
    x, y = smooth_curve()
    seg = segment(y)
    keys = characteristic_frames(y, x, segmentation=seg)
    assert keys[0] == 0 and keys[-1] == len(y) - 1
    assert 5 < len(keys) < len(y) // 2
    dev = np.abs(natural_spline(x[keys], seg.flattened[keys], x) - seg.flattened)
    assert dev[~seg.interior_mask].max() <= isd_tolerance(seg.amplitude_width)
    # and the refinement was needed: the spline through the ends alone is far off
    assert np.abs(natural_spline(x[[0, -1]], y[[0, -1]], x) - y).max() > 3 * isd_tolerance(seg.amplitude_width)


def test_tolerance_is_a_share_of_half_the_amplitude_width():
    # A 100-degree drop, then flat but for a bump of height d at frame 15: the bump is refined in only when
    # d exceeds 0.13 * W / 2 = 6.5 degrees (a reading relative to W itself would need d > 13).
    def graph(d: float) -> np.ndarray:
        y = np.zeros(21)
        y[0] = 100.0
        y[15] = d
        return y

    assert 15 in characteristic_frames(graph(9.0))
    assert 15 not in characteristic_frames(graph(5.0))
    assert 15 not in characteristic_frames(graph(9.0), threshold=0.26)


def test_scale_free():
    x, y = smooth_curve(seed=4)
    assert np.array_equal(characteristic_frames(y, x), characteristic_frames(8.0 * y, x))


def test_smaller_threshold_more_frames():
    x, y = smooth_curve(seed=5)
    counts = [len(characteristic_frames(y, x, threshold=t)) for t in (0.5, 0.13, 0.03)]
    assert counts[0] < counts[1] < counts[2]


def test_threshold_zero_takes_every_frame_the_spline_misses():
    x = np.arange(40) / 30.0
    y = 30 * np.sin(7 * x) + 5 * x**2
    assert len(characteristic_frames(y, x, threshold=0.0)) == 40


def test_a_line_needs_only_its_ends():
    y = 3.0 * np.arange(50) + 1.0
    assert len(segment(y).straight) == 0
    assert characteristic_frames(y).tolist() == [0, 49]


def test_natural_spline_is_scipys_natural_cubic_spline():
    rng = np.random.default_rng(0)
    for k in (2, 3, 4, 17):
        xk = np.sort(rng.uniform(0, 3, k))
        yk = rng.normal(size=(k, 3))
        x = np.linspace(xk[0], xk[-1], 200)
        ref = CubicSpline(xk, yk, bc_type="natural")(x)
        assert np.allclose(natural_spline(xk, yk, x), ref, atol=1e-10, rtol=0)
        assert np.allclose(natural_spline(xk, yk[:, 1], x), ref[:, 1], atol=1e-10, rtol=0)
