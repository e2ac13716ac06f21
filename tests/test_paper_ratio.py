"""Paper method: ratio control; keep=0.4 keeps exactly round(0.4 F) keys per joint, first and last included."""

from __future__ import annotations

import numpy as np
import pytest

from kfusd.paper.pipeline import extract
from kfusd.paper.ratio import meet_keep, target_count


def graphs(n: int = 120, seed: int = 2) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = np.arange(n) / 30.0
    g = np.stack(
        [
            60 * np.sin(1.7 * x + rng.uniform(0, 6)) + 10 * np.sin(6.1 * x),
            25 * np.cos(2.9 * x) + rng.normal(scale=0.3, size=n),
            np.where(x < 2, 0.0, 40 * np.sin(3.3 * (x - 2)) ** 2),  # starts with a straight section
        ],
        axis=1,
    )
    return x, g


def test_target_count():
    assert target_count(51, 0.4) == 20  # 20.4
    assert target_count(62, 0.4) == 25  # 24.8
    assert target_count(25, 0.5) == 13  # 12.5 rounds up
    assert target_count(10, 0.05) == 2  # at least the first and last frame
    assert target_count(2, 0.4) == 2 and target_count(1, 0.4) == 1
    assert target_count(40, 1.0) == 40
    with pytest.raises(ValueError):
        target_count(40, 0.0)


@pytest.mark.parametrize("keep", [0.05, 0.2, 0.4, 0.6, 0.9])
def test_keep_is_met_exactly(keep):
    x, g = graphs()
    free = len(extract(g, x).reduced)
    res = meet_keep(g, x, keep)
    assert len(res.keys) == res.target == target_count(120, keep)
    assert res.keys[0] == 0 and res.keys[-1] == 119
    assert np.all(np.diff(res.keys) > 0)
    if keep in (0.05, 0.9):  # far from the default result: the priority adjustment must have acted
        assert abs(free - res.target) > 10


def test_keep_searches_the_threshold():
    x, g = graphs(seed=9)
    res = meet_keep(g, x, 0.25)
    assert res.threshold != pytest.approx(0.13)
    # the run it kept is the method's own output near the target, not the default run
    assert abs(len(res.extraction.reduced) - res.target) < abs(len(extract(g, x).reduced) - res.target)


def test_more_keys_less_error():
    from kfusd.paper.reconstruct import reconstruction_error

    x, g = graphs(seed=3)
    errors = [reconstruction_error(g, meet_keep(g, x, k).keys, x).max for k in (0.1, 0.3, 0.6)]
    assert errors[0] > errors[1] > errors[2]
