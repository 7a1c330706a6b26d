"""The acceptance figures of a robust profile (studies/robust.py)."""

from __future__ import annotations

import math

from fcopt.studies.robust import Targets


def _targets(p5, best_p5):
    gain = p5 / best_p5 if best_p5 > 0 else (math.inf if p5 > 0 else math.nan)
    return Targets("position", p5, best_p5, gain, 7.0, 7.1, 7.0 / 7.1, 1.6, 0.85)


def test_a_p5_of_zero_meets_no_gain_target():
    """At natural gas 20 bar about 30 % of the drawn rigs cannot start (close_dp above the held
    piston's dp): every schedule's p5 is 0 and their ratio 0/0 says nothing. The targets are
    missed then, not met by an infinite gain; a positive p5 over a zero one still is a gain."""
    assert not _targets(0.0, 0.0).met
    assert _targets(1.0, 0.0).met
    assert _targets(2.0, 1.0).met and not _targets(1.5, 1.0).met


class _Level:
    """A stand-in for a solved level: its profile names the level it came from."""

    def __init__(self, level):
        self.profile_time = f"profile {level:g}"
        self.level = level


def _chain(fails, levels):
    """Run solve_levels with a solver that fails where ``fails(level, warm, references)`` is
    true, recording every call as (level, warm level or None, references)."""
    from fcopt.errors import InfeasibleError
    from fcopt.studies.robust import solve_levels

    calls = []

    def solve(level, warm, references):
        calls.append((level, None if warm is None else warm.level, tuple(references)))
        if fails(level, warm, references):
            raise InfeasibleError(f"level {level:g} failed")
        return _Level(level)

    solved, failed = solve_levels(levels, solve, "nominal")
    return calls, sorted(solved), failed


def test_the_full_spread_comes_first_and_each_side_is_warm_from_its_neighbour_towards_it():
    # the main result (level 1) does not depend on the frontier's levels: it is solved first,
    # from the guesses; a warm solve that fails is solved once more from the guesses, the
    # level it was warm from first among the references
    calls, solved, failed = _chain(lambda level, warm, refs: level == 1.25 and warm is not None,
                                   levels=(0.25, 0.5, 1.0, 1.25, 1.5))
    assert solved == [0.25, 0.5, 1.0, 1.25, 1.5] and failed == {}
    assert calls == [(1.0, None, ("nominal",)), (1.25, 1.0, ("nominal",)), (1.25, None, ("profile 1", "nominal")),
                     (1.5, 1.25, ("nominal",)), (0.5, 1.0, ("nominal",)), (0.25, 0.5, ("nominal",))]


def test_a_level_that_fails_both_ways_ends_its_side_only():
    calls, solved, failed = _chain(lambda level, warm, refs: level in (0.5, 1.25), levels=(0.25, 0.5, 1.0, 1.25, 1.5))
    assert solved == [1.0] and set(failed) == {0.5, 1.25}
    assert failed[1.25] == "level 1.25 failed; from the guesses: level 1.25 failed"
    assert [c[0] for c in calls] == [1.0, 1.25, 1.25, 0.5, 0.5]       # nothing tried at 1.5 or 0.25


def test_the_full_spread_failing_stops_the_chain():
    calls, solved, failed = _chain(lambda level, warm, refs: level == 1.0, levels=(0.5, 1.0, 1.5))
    assert solved == [] and list(failed) == [1.0] and len(calls) == 1
