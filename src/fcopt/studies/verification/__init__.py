"""Verification of the plant model: the paper's §4 studies and the numerics behind them.

Each study simulates the rig several times through one :class:`SimulationRunner`, condenses
every run into :class:`RunFigures` and states its verdicts as :class:`Check` objects (an
inequality with a stated limit, every limit a field of :class:`VerificationPlan` with its
reason):

* ``tolerance``: rtol 1e-5 .. 1e-10 with atol scaled alike; the problem's rtol must give the
  measuring time of rtol 1e-9 within 0.5 %.
* ``grid`` / ``pipe_grid``: cells per cylinder volume 4 .. 32 and pipe cells 2 .. 16 at a tight
  tolerance; the problem's grid within 3 % of the finest in measuring time, the dp and v series
  approaching the finest grid's, and dp over the start-up transient within 2 Pa of it.
* ``settings``: the problem's tolerance on 8 .. 32 cells with several output steps and BDF
  order 5 (CVODES' default, which lets the acoustic modes ring).
* ``voltage``, ``rise_time``, ``flow``: the paper's Figs. 6-8 as inequalities with margins.
* ``laws``: what the baseline's window rests on (the empirical coefficients changed one by one).
* ``initial_state``: perturbed starts converge to the same motion.
* ``solver``: scipy's Radau IIA on the same right-hand side gives the same run.

Modules: :mod:`.runner` (the simulations and their outcomes), :mod:`.records` (figures,
checks, studies), :mod:`.plan`,
:mod:`.numerics` and :mod:`.paper` (the studies), :mod:`.replay` (the Radau replay) and
:mod:`.report` (:func:`run_verification`, the report and its Markdown). Series are compared
by :mod:`fcopt.simulate.series` (on event-aware grids); plots are in
:mod:`fcopt.plots_verification`.
"""

from fcopt.studies.verification.numerics import (PERTURBATIONS, grid_study, initial_state_study, perturbed_start,
                                                 pipe_grid_study, settings_study, solver_study, tolerance_study)
from fcopt.studies.verification.paper import flow_study, law_study, rise_time_study, voltage_study
from fcopt.studies.verification.plan import VerificationPlan
from fcopt.studies.verification.records import START_UP_FRACTION, Check, RunFigures, Study
from fcopt.studies.verification.replay import ReplayRun, radau_functions, radau_replay
from fcopt.studies.verification.report import (STUDIES, STUDY_KEYS, ModelVerificationReport, StudyFunction,
                                               planned_runs, run_verification)
from fcopt.studies.verification.runner import RunOutcome, SimulationRunner, VerificationProgress
from fcopt.simulate.series import (SeriesDifference, difference_series, event_segments,
                                               series_difference, time_to_reach)

__all__ = ["Check", "ModelVerificationReport", "PERTURBATIONS", "ReplayRun", "RunFigures", "RunOutcome",
           "START_UP_FRACTION", "STUDIES", "STUDY_KEYS", "SeriesDifference", "SimulationRunner", "Study",
           "StudyFunction", "VerificationProgress", "VerificationPlan", "difference_series", "event_segments", "flow_study",
           "grid_study", "initial_state_study", "law_study", "perturbed_start", "pipe_grid_study", "planned_runs",
           "radau_functions", "radau_replay", "rise_time_study", "run_verification", "series_difference",
           "settings_study", "solver_study", "time_to_reach", "tolerance_study", "voltage_study"]
