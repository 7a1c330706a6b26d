"""The dp loop's gain tuning (fcopt.design.feedback): the grid and the choice on training rigs."""

import numpy as np
import pytest

from fcopt.design.feedback import KP_GRID, TI_GRID_S, gain_pairs, tune_gains
from fcopt.design.ramp import tail_mean


def test_the_grid_is_no_loop_then_every_gain_and_integral_time():
    pairs = gain_pairs()
    assert pairs[0] == (0.0, 0.0)
    assert len(pairs) == 1 + (len(KP_GRID) - 1) * len(TI_GRID_S)
    assert (2.5e-3, 2.5e-3 / 0.5) in pairs


def test_the_tuning_keeps_the_pair_whose_lowest_tenth_is_longest():
    """A stand-in for the training rigs (20 windows per pair): one pair has the best shortest
    window, another the best mean, a third the best lowest tenth (the mean of the two shortest):
    the third wins; the table holds every pair's times and criterion."""
    pairs = gain_pairs()
    base = np.linspace(4.0, 4.5, 20)
    special = {pairs[1]: np.r_[3.0, np.full(19, 4.2)],               # shortest 3.0, tail 3.6
               pairs[2]: np.r_[2.9, 2.9, np.full(18, 5.0)],          # best mean (4.79), tail 2.9
               pairs[5]: np.r_[3.5, 3.9, np.full(18, 4.0)],          # tail 3.7: the longest
               pairs[7]: np.r_[3.55, 3.55, np.full(18, 3.6)]}        # best shortest (3.55), tail 3.55
    worse = 0.5 * base                                               # every other pair: tail ~2.0

    def evaluate(g):
        return special.get((g.kp_v_per_pa, g.ki_v_per_pa_s), worse)

    tuning = tune_gains(evaluate, start_position_m=0.45)
    assert (tuning.gains.kp_v_per_pa, tuning.gains.ki_v_per_pa_s) == pairs[5]
    assert len(tuning.table) == len(pairs) and tuning.start_position_m == 0.45
    row = tuning.table[5]
    assert row["tail_mean_s"] == pytest.approx(tail_mean(special[pairs[5]])) == pytest.approx(3.7)
    assert row["min_s"] == 3.5 and row["measuring_time_s"] == special[pairs[5]].tolist()
    assert tuning.to_dict()["gains"] == {"kp_v_per_pa": pairs[5][0], "ki_v_per_pa_s": pairs[5][1]}


def test_ties_in_the_lowest_tenth_go_to_the_longer_mean():
    pairs = gain_pairs()
    good = {pairs[3]: np.r_[3.0, np.full(9, 4.0)], pairs[4]: np.r_[3.0, np.full(9, 4.4)]}

    def evaluate(g):
        return good.get((g.kp_v_per_pa, g.ki_v_per_pa_s), np.full(10, 1.0))

    tuning = tune_gains(evaluate, start_position_m=0.4)
    assert (tuning.gains.kp_v_per_pa, tuning.gains.ki_v_per_pa_s) == pairs[4]
