"""drivers.unwrap: a wrapping count (hardware counter, absolute encoder) made unbounded."""

from __future__ import annotations

import random

import pytest

from drivers.unwrap import Unwrapper, wrap_delta


@pytest.mark.parametrize("floor,ceiling", [(0, 255), (0, 65535), (0, 2**32 - 1), (0, 999),
                                           (1000, 4999), (0, 6), (3, 9)])
def test_unwrap_reconstructs_a_random_walk_at_any_ceiling(floor: int, ceiling: int) -> None:
    period = ceiling - floor + 1
    rng = random.Random(period)
    step = max(1, (period - 1) // 2 - 1)
    true = rng.randrange(-10 * period, 10 * period)
    start = true
    unwrapper = Unwrapper(period)
    first = unwrapper.update(floor + (true - floor) % period)
    for _ in range(2000):
        true += rng.randint(-step, step)
        raw = floor + (true - floor) % period
        assert floor <= raw <= ceiling
        assert unwrapper.update(raw) - first == true - start


def test_wrap_delta_is_the_shortest_difference() -> None:
    assert wrap_delta(65535, 65536) == -1
    assert wrap_delta(-65535, 65536) == 1
    assert wrap_delta(2, 7) == 2 and wrap_delta(4, 7) == -3 and wrap_delta(-4, 7) == 3
    assert wrap_delta(2**32 - 5, 2**32) == -5
    with pytest.raises(ValueError):
        Unwrapper(1)
