"""Studies built on many simulations: verification of the plant model, and the studies engine
(cases of a task on a Dask cluster with a transactional store) with sweeps and sensitivities."""

from fcopt.studies.verification import (Check, ModelVerificationReport, RunFigures, RunOutcome, SeriesDifference,
                                        SimulationRunner, Study, VerificationPlan, difference_series, event_segments,
                                        flow_study, grid_study, initial_state_study, law_study, pipe_grid_study,
                                        radau_replay, rise_time_study, run_verification, series_difference,
                                        settings_study, solver_study, tolerance_study, voltage_study)

__all__ = ["Check", "ModelVerificationReport", "RunFigures", "RunOutcome", "SeriesDifference", "SimulationRunner",
           "Study", "VerificationPlan", "difference_series", "event_segments", "flow_study", "grid_study",
           "initial_state_study", "law_study", "pipe_grid_study", "radau_replay", "rise_time_study",
           "run_verification", "series_difference", "settings_study", "solver_study", "tolerance_study",
           "voltage_study"]

from fcopt.studies.cases import Case, case_key  # noqa: E402
from fcopt.studies.engine import CaseResult, StudyEngine, StudyProgress, StudyResult  # noqa: E402
from fcopt.studies.sensitivity import (GlobalSensitivity, KeySensitivity, LocalSensitivity,  # noqa: E402
                                       global_sensitivity, local_sensitivity)
from fcopt.studies.optimum import OptimumSensitivity, nlp_parameter_keys, optimum_sensitivity  # noqa: E402
from fcopt.studies.store import StudyStore  # noqa: E402
from fcopt.studies.sweep import SweepDesign, SweepResult, make_design, run_sweep  # noqa: E402
from fcopt.studies.tasks import (FunctionTask, OptimizeTask, SimulateTask, TaskOutput, make_task,  # noqa: E402
                                 register_task)
from fcopt.studies.uncertainty import uncertain_inputs, with_fit_uncertainty  # noqa: E402

__all__ += ["Case", "CaseResult", "FunctionTask", "GlobalSensitivity", "KeySensitivity", "LocalSensitivity",
            "OptimizeTask", "OptimumSensitivity", "SimulateTask", "StudyEngine", "StudyProgress", "StudyResult", "StudyStore",
            "SweepDesign", "SweepResult", "TaskOutput", "case_key", "global_sensitivity", "local_sensitivity",
            "make_design", "make_task", "nlp_parameter_keys", "optimum_sensitivity", "register_task", "run_sweep", "uncertain_inputs", "with_fit_uncertainty"]
