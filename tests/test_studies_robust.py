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
