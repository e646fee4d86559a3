"""The benchmarks' shared statistics (bench/common.py): what every results table's spread columns show."""

from __future__ import annotations

import pytest

from bench.common import spread


@pytest.mark.parametrize("times", [[1.07, 1.884], [2.097, 4.063], [0.5, 0.9, 3.0], [1.0, 1.0, 1.0, 9.0]])
def test_quartiles_stay_within_the_extremes(times: list[float]) -> None:
    found = spread(times)
    assert found["min"] <= found["q1"] <= found["median"] <= found["q3"] <= found["max"], found


def test_the_spread_of_a_known_sample() -> None:
    assert spread([4.0, 1.0, 3.0, 2.0, 5.0]) == {
        "n": 5,
        "median": 3.0,
        "q1": 2.0,
        "q3": 4.0,
        "min": 1.0,
        "max": 5.0,
    }
    assert spread([7.0]) == {"n": 1, "median": 7.0, "q1": 7.0, "q3": 7.0, "min": 7.0, "max": 7.0}
