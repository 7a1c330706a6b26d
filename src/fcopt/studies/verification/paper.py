"""The paper's parameter studies (§4, Figs. 6-8) as inequalities, and the law sensitivities.

Every study has the signature ``study(problem, plan=None, runner=None) -> Study`` (see
:mod:`fcopt.studies.verification.numerics`).
"""

from __future__ import annotations

import math

from fcopt.problem import Problem
from fcopt.studies.verification.numerics import prepared
from fcopt.studies.verification.plan import VerificationPlan
from fcopt.studies.verification.records import START_UP_FRACTION, Study, compared, figures_of, make_check
from fcopt.studies.verification.runner import SimulationRunner


def _steps(values: list[float]) -> list[float]:
    return [b - a for a, b in zip(values[:-1], values[1:], strict=True)]


# ---- Fig. 6: the control voltage ---------------------------------------------------------------

def voltage_study(problem: Problem, plan: VerificationPlan | None = None,
                  runner: SimulationRunner | None = None) -> Study:
    """Fig. 6: the same start-up at every voltage; higher voltage, higher peak and end velocity.

    The end velocity is held to the paper where eq. 16 sets the thrust at the end of the stroke;
    a run that ends at the inverter's thrust limit is named in the check (there the voltage no
    longer sets the thrust, a regime the paper's law does not have), and over all voltages the
    end velocity must not fall.
    """
    plan, runner = prepared(problem, plan, runner)
    volts = sorted(plan.voltages_v)
    motor = problem.motor
    outcomes = [runner.simulate(f"{u:g} V", problem, voltage_v=u) for u in volts]
    figs = [figures_of(o, u, max_force_n=motor.max_force_n, force_width_n=problem.smoothing.force_width_n)
            for u, o in zip(volts, outcomes, strict=True)]
    m, noise = plan.velocity_margin_m_per_s, plan.velocity_noise_m_per_s
    starts = [f.start_up_time_s for f in figs]
    spread = (max(starts) - min(starts)) / min(starts) if all(math.isfinite(t) for t in starts) else float("nan")
    peak_steps = _steps([f.peak_velocity_m_per_s for f in figs])
    smallest_peak = min(peak_steps) if peak_steps else float("nan")
    law = [f for f in figs if not f.thrust_limited_at_end and not f.error]
    limited = [f for f in figs if f.thrust_limited_at_end]
    law_steps = _steps([f.end_velocity_m_per_s for f in law])
    smallest_law = min(law_steps) if len(law) >= plan.min_law_voltages else float("nan")
    end_steps = _steps([f.end_velocity_m_per_s for f in figs])
    smallest_end = min(end_steps) if end_steps else float("nan")
    at_limit = (f"; at {', '.join(f.label for f in limited)} the motor ends the stroke at the inverter's thrust limit "
                f"({motor.max_force_n:g} N), where the voltage no longer sets the thrust and the end velocity does not "
                f"rise ({', '.join(f'{f.end_velocity_m_per_s:.4f}' for f in limited)} m/s): the paper's statement "
                "holds below the limit only" if limited else "")
    weak = [f.label for f in figs if not f.thrust_limited_at_start_up and not f.error]
    below = (f"; at {', '.join(weak)} eq. 16 gives less than the inverter's limit before half the gas velocity, "
             "so the start-up there depends on the voltage" if weak else "")
    checks = (
        make_check("voltage", "the same start-up",
                   f"the time from release to half the gas velocity agrees within {plan.start_up_tolerance:.0%} over "
                   f"the voltages ({', '.join(f'{t:.3f}' for t in starts)} s; paper Fig. 6: 'the acceleration is the "
                   f"same'){below}; relative spread", spread, plan.start_up_tolerance,
                   spread < plan.start_up_tolerance),
        make_check("voltage", "peak velocity rises with voltage",
                   f"each higher voltage raises the peak velocity by more than {m:g} m/s (paper Fig. 6); smallest step",
                   smallest_peak, m, smallest_peak > m),
        make_check("voltage", "end velocity rises with voltage",
                   f"each higher voltage raises the end velocity by more than {m:g} m/s (paper Fig. 6), over the "
                   f"voltages whose run ends below the thrust limit ({', '.join(f.label for f in law) or 'none'}; at "
                   f"least {plan.min_law_voltages} needed){at_limit}; smallest step",
                   smallest_law, m, smallest_law > m),
        make_check("voltage", "end velocity never falls with voltage",
                   f"no higher voltage lowers the end velocity by more than {noise:g} m/s (the numerical noise), at "
                   "or below the thrust limit; smallest step", smallest_end, -noise, smallest_end > -noise),
    )
    notes = (f"constant control voltage from release, {problem.flow.flow_m3_per_h:g} m3/h",
             "peak velocity: largest v of the run; end velocity: v at the end of the run (the end of the stroke, "
             "the same position for every run); end thrust: the motor's thrust there, 'at limit' within "
             f"{problem.smoothing.force_width_n:g} N (the clamp's smoothing width) of {motor.max_force_n:g} N",
             f"start-up: the time from release to {START_UP_FRACTION:.0%} of the gas velocity; while the inverter's "
             "current limit caps the thrust it is the same at every voltage; max acceleration is reported, not "
             "checked (it is reached after the start-up, where a low voltage falls below the limit)")
    return Study(key="voltage", title="Control voltage (paper Fig. 6)", parameter="control voltage / V",
                 runs=tuple(figs), reference="", checks=checks, notes=notes, outcomes=tuple(outcomes))


# ---- Fig. 7: the inverter's rise time ----------------------------------------------------------

def rise_time_study(problem: Problem, plan: VerificationPlan | None = None,
                    runner: SimulationRunner | None = None) -> Study:
    """Fig. 7: shorter inverter rise time -> higher acceleration in the start-up, the same end velocity."""
    plan, runner = prepared(problem, plan, runner)
    rises = sorted(plan.rise_times_s)
    outcomes = [runner.simulate(f"{rt:g} s", problem.replace(**{"motor.ramp_rise_time_s": rt})) for rt in rises]
    own = problem.motor.ramp_rise_time_s
    ref = outcomes[rises.index(own)] if own in rises else outcomes[0]
    figs = [compared(figures_of(o, rt), o, ref) for rt, o in zip(rises, outcomes, strict=True)]
    acc = [f.start_up_acceleration_m_per_s2 for f in figs]
    gains = [a / b - 1.0 for a, b in zip(acc[:-1], acc[1:], strict=True)]
    smallest = min(gains) if gains else float("nan")
    ends = [f.end_velocity_m_per_s for f in figs]
    spread = max(ends) - min(ends)
    tol = plan.end_velocity_tolerance_m_per_s
    checks = (
        make_check("rise_time", "shorter rise, faster start-up",
                   f"each shorter rise time raises the mean acceleration from release to half the gas velocity by more "
                   f"than {plan.start_up_margin:.0%} (paper Fig. 7: 'a lower rising time results in a higher "
                   f"acceleration'; {', '.join(f'{a:.3f}' for a in acc)} m/s²); smallest relative gain",
                   smallest, plan.start_up_margin, smallest > plan.start_up_margin),
        make_check("rise_time", "same end velocity",
                   f"end velocities agree within {tol:g} m/s (paper Fig. 7: 'almost the same at the end'); spread",
                   spread, tol, spread < tol),
    )
    notes = (f"constant {problem.baseline.voltage_v:g} V; [motor] ramp_rise_time_s varied (10-90 % of the inverter's "
             f"output), its 10 % point fixed at ramp_start_s = {problem.motor.ramp_start_s:g} s",
             f"start-up acceleration: {START_UP_FRACTION:.0%} of the gas velocity over the time to reach it; the max "
             "acceleration (largest dv/dt) is reported, not checked: where it is reached at the thrust limit it "
             "hardly depends on the rise time; end velocity: v at the end of the stroke")
    return Study(key="rise_time", title="Inverter rise time (paper Fig. 7)", parameter="rise time / s",
                 runs=tuple(figs), reference=f"{own:g} s", checks=checks, notes=notes, outcomes=tuple(outcomes))


# ---- Fig. 8: the flow ----------------------------------------------------------------------------

def _dp_class(mean_dp: float, margin: float) -> int:
    """-1 negative, 0 near zero, +1 positive (nan counts as near zero and fails elsewhere)."""
    if not math.isfinite(mean_dp):
        return 0
    return -1 if mean_dp < -margin else (1 if mean_dp > margin else 0)


def flow_study(problem: Problem, plan: VerificationPlan | None = None, runner: SimulationRunner | None = None) -> Study:
    """Fig. 8: at one voltage, lower flow -> negative dp, higher flow -> positive dp."""
    plan, runner = prepared(problem, plan, runner)
    flows = sorted(plan.flows_m3_per_h)
    u = plan.flow_voltage_v
    outcomes = [runner.simulate(f"{q:g} m3/h", problem.replace(**{"flow.flow_m3_per_h": q}), voltage_v=u)
                for q in flows]
    figs = [figures_of(o, q, dp_window_s=plan.dp_window_s) for q, o in zip(flows, outcomes, strict=True)]
    m = plan.dp_margin_pa
    classes = [_dp_class(f.mean_dp_pa, m) for f in figs]
    # violations: a class that falls back along the flows, a lowest flow that is not negative, a
    # highest flow that is not positive, a failed run
    violations = (sum(1 for x, y in zip(classes[:-1], classes[1:], strict=True) if y < x) + (classes[0] != -1)
                  + (classes[-1] != 1) + sum(1 for f in figs if f.error))
    names = {-1: "negative", 0: "near zero", 1: "positive"}
    a, b = plan.dp_window_s
    checks = (
        make_check("flow", "dp sign follows the flow",
                   f"mean dp over {a:g}-{b:g} s is negative (< -{m:g} Pa) at the lowest flow, positive (> {m:g} Pa) at "
                   "the highest, and never falls back to a lower class along the flows (paper Fig. 8); classes: "
                   + ", ".join(f"{f.label} {names[c]}" for f, c in zip(figs, classes, strict=True)) + "; violations",
                   float(violations), 0.0, violations == 0),
    )
    notes = (f"constant {u:g} V at every flow; the flow enters as a parameter of one built plant (its scaling "
             f"from {problem.flow.flow_m3_per_h:g} m3/h)",
             f"mean dp: average of dp over {a:g}-{b:g} s (after the acceleration); |mean dp| <= {m:g} Pa (half the "
             "band) counts as near zero",
             "once the check valve opens (at its opening pressure) it caps dp, so mean dp need not grow with the "
             "flow beyond that; the check asks for the sign only")
    return Study(key="flow", title="Air flow rate (paper Fig. 8)", parameter="flow / (m3/h)", runs=tuple(figs),
                 reference="", checks=checks, notes=notes, outcomes=tuple(outcomes))


# ---- what the figures depend on: the empirical laws' coefficients ---------------------------------

#: The law study's "leakage" change scales both coefficients of eq. 4.
LEAKAGE_KEYS: tuple[str, ...] = ("leakage.a_m3_per_s_sqrt_pa", "leakage.b_m3_per_s")


def law_study(problem: Problem, plan: VerificationPlan | None = None, runner: SimulationRunner | None = None) -> Study:
    """The baseline's measuring time and window when one empirical coefficient changes.

    Informative (no checks): the coefficients of the motor, leakage, cable and meter laws are
    empirical, and this shows how much the verified figures rest on each of them.
    """
    plan, runner = prepared(problem, plan, runner)
    cases = [("nominal", problem)]
    for label, key, factor in plan.law_changes:
        keys = LEAKAGE_KEYS if key == "leakage" else (key,)
        cases.append((label, problem.replace(**{k: problem.get(k) * factor for k in keys})))
    outcomes = [runner.simulate(label, prob) for label, prob in cases]
    ref = outcomes[0]
    figs = [compared(figures_of(o, float(i)), o, ref) for i, o in enumerate(outcomes)]
    notes = (f"constant {problem.baseline.voltage_v:g} V (the baseline); each run changes one coefficient by the "
             "stated factor, everything else as in the problem file",
             "ΔT / T against the nominal run; the window's start and end show where the change acts (start-up or "
             "drift), 'limited by' which condition of the valid window ends it")
    return Study(key="laws", title="Law coefficients (what the figures depend on)", parameter="coefficient change",
                 runs=tuple(figs), reference="nominal", checks=(), notes=notes, outcomes=tuple(outcomes))


__all__ = ["LEAKAGE_KEYS", "flow_study", "law_study", "rise_time_study", "voltage_study"]
