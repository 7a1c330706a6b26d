"""The leak-balancing ramp (design/ramp.py): the correction's shape and the search, on stand-ins."""

from __future__ import annotations

import numpy as np
import pytest

from fcopt.design.ramp import START, LeakBalancingRamp, design_ramp, tail_mean
from fcopt.simulate import VoltageProfile

#: A reference by position: 1.9 V rising by 0.1 V over the stroke, knots every 0.05 m.
KNOTS = np.round(np.arange(0.1, 3.6001, 0.05), 6)
REFERENCE = VoltageProfile(by="position", knots=tuple(KNOTS), voltages_v=tuple(1.9 + 0.1 * (KNOTS - 0.1) / 3.5))


def _u(profile: VoltageProfile, s: float) -> float:
    return float(np.interp(s, profile.knots, profile.voltages_v))


def test_the_correction_holds_its_offsets_and_ramps_linearly_between_them():
    ramp = LeakBalancingRamp(0.04, -0.03, 1.5, 2.5, 0.5)
    out = ramp.apply(REFERENCE)
    assert out.by == "position"
    assert set(REFERENCE.knots) <= set(out.knots)          # the reference's shape is kept exactly
    for s, du in ((0.3, 0.0), (0.49, 0.0), (0.7, 0.04), (1.5, 0.04), (2.0, 0.005), (2.5, -0.03), (3.4, -0.03)):
        # 1e-12 V: both interpolate the same knots; the step at from_m is 1 mm wide (STEP_WIDTH_M)
        assert _u(out, s) - _u(REFERENCE, s) == pytest.approx(du, abs=1e-12), s
    with pytest.raises(ValueError, match="by position"):
        ramp.apply(VoltageProfile(by="time", knots=(0.0, 1.0), voltages_v=(1.9, 1.9)))


def test_tail_mean_is_the_mean_of_the_lowest_tenth():
    assert tail_mean(np.arange(20.0)) == pytest.approx(0.5)          # the lowest 2 of 20
    assert tail_mean(np.array([3.0, 1.0, 2.0])) == pytest.approx(1.0)  # at least one value


def test_the_search_finds_the_best_ramp_of_a_known_objective_and_holds_the_floor():
    """A stand-in for the simulations whose optimum is known: the training rigs' times fall off
    quadratically around offsets of +30 mV (before the ramp) and -30 mV (after it); the nominal
    rig loses 1000 s/V^2 times the first offset squared, so a floor of 3.5 s caps that offset
    at 22.4 mV. The search must end on the floor with the second offset near -30 mV."""
    window = (0.5, 3.5)
    ref_u = {s: _u(REFERENCE, s) for s in (0.6, 3.45)}

    def evaluate(profile):
        d1 = _u(profile, 0.6) - ref_u[0.6]
        d2 = _u(profile, 3.45) - ref_u[3.45]
        train = 3.0 - 500.0 * ((d1 - 0.03) ** 2 + (d2 + 0.03) ** 2) - 0.01 * np.arange(20)
        return np.r_[4.0 - 1000.0 * d1 ** 2, train]

    design = design_ramp(REFERENCE, window, evaluate, nominal_floor_s=3.5, max_evaluations=120)
    r = design.ramp
    assert r.from_m == 0.5 and window[0] <= r.ramp_start_m <= r.ramp_end_m <= window[1]
    # the floor binds (4 - 1000 d1^2 = 3.5 at d1 = 22.4 mV): within 10 ms of it, not below by more
    assert design.nominal_measuring_time_s == pytest.approx(3.5, abs=0.01)
    assert r.end_offset_v == pytest.approx(-0.03, abs=3e-3)
    assert design.tail_mean_s > design.reference_tail_mean_s
    # the budget, the reference and Nelder-Mead's last simplex step (up to n + 2 = 6 profiles)
    assert design.evaluations <= 120 + 1 + 6 and design.training_measuring_time_s.size == 20
    assert design.summary()["ramp"]["end_offset_v"] == r.end_offset_v
    # the search starts where START says (shares of the window, offsets of the mean voltage)
    assert START[0] > 0 > START[1] and 0 < START[2] < START[3] < 1


def test_where_no_ramp_beats_the_reference_the_reference_is_the_result():
    """Training times that only fall with any offset: the search returns zero offsets."""
    def evaluate(profile):
        du = np.asarray(profile.voltages_v) - np.interp(profile.knots, REFERENCE.knots, REFERENCE.voltages_v)
        return np.full(11, 3.0 - 100.0 * float(np.max(np.abs(du))))

    design = design_ramp(REFERENCE, (0.5, 3.5), evaluate, nominal_floor_s=1.0, max_evaluations=20)
    assert design.ramp.start_offset_v == 0.0 and design.ramp.end_offset_v == 0.0
    assert design.tail_mean_s == design.reference_tail_mean_s == 3.0
