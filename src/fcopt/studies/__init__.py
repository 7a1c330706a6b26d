"""Studies built on many simulations: verification of the plant model (more to come)."""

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
