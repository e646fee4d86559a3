"""The seeds of the random small instances that the solvers are checked on, and the soak that moves them.

The tests that check an encoding against brute force (or one encoding against the other) on seeded random
instances take their seeds from :func:`seeds` and are parametrised by :func:`over_seeds`, which marks them
``soak``. A normal run uses the fixed ranges the suite has always used: quick and the same every time. With
``CATPLAN_SOAK_OFFSET=N`` in the environment every range moves up by N, so ``make soak`` (README: "Running the
tests") runs the same checks on instances no normal run sees. Why: the suite's few hundred instances did not
show a bound a rounding error below the optimum that 12.6k fresh ones did (docs/design.md §4.4); such a soak
is too slow for every run, not for a night.

The tests that count what the instances exercise (every operator, negated CATs, counts above 1, ...) read the
same ranges but are not marked ``soak``: they guard the fixed ranges against a change of the generators. A
moved range may lack a rare feature (the 24 team instances from seed 1000 have no required agent decided
unsatisfiable), which says nothing about the solvers: of ten moved ranges (offsets 1000 to 10000), seven
lacked one feature of one such test, and each of those tests held on at least seven of the ten.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Mapping
from typing import TypeVar, cast

import pytest

OFFSET_VARIABLE = "CATPLAN_SOAK_OFFSET"
"""The environment variable that moves every range of :func:`seeds` (unset: 0)."""

_Test = TypeVar("_Test", bound=Callable[..., object])


def soak_offset(environ: Mapping[str, str] = os.environ) -> int:
    """How far the seed ranges move: ``CATPLAN_SOAK_OFFSET``, a whole number of at least 0 (unset or empty:
    0). Anything else is an error, not a silent 0: a soak that ran the usual seeds would report nothing new.
    """
    raw = environ.get(OFFSET_VARIABLE, "").strip()
    if not raw:
        return 0
    try:
        offset = int(raw)
    except ValueError:
        offset = -1
    if offset < 0:
        raise ValueError(f"{OFFSET_VARIABLE} must be a whole number of at least 0, not {raw!r}")
    return offset


def seeds(count: int, start: int = 0) -> range:
    """``count`` consecutive seeds from ``start``, moved by :func:`soak_offset`."""
    if count < 1:
        raise ValueError(f"a seed range needs at least one seed, not {count}")
    first = start + soak_offset()
    return range(first, first + count)


def over_seeds(values: Iterable[int]) -> Callable[[_Test], _Test]:
    """``@pytest.mark.parametrize("seed", values)`` and the ``soak`` mark, for a test over random instances
    (``values`` from :func:`seeds`, or a part of such a range)."""
    chosen = list(values)

    def apply(test: _Test) -> _Test:
        # pytest's mark decorators are typed to return Any; they return the test they were given.
        return cast(_Test, pytest.mark.soak(pytest.mark.parametrize("seed", chosen)(test)))

    return apply
