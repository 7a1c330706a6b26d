"""What the verification studies vary, and the limits of their checks, each with its reason."""

from __future__ import annotations

from dataclasses import dataclass, replace

from fcopt.problem import Problem


@dataclass(frozen=True)
class VerificationPlan:
    """What the studies vary, and the limits of their checks.

    The defaults are the paper's conditions for the prototype rig (§4: 8 + 4 cells, rtol 1e-6,
    Figs. 6-8). Values relative to the problem (voltages around its baseline) are resolved by
    :meth:`for_problem`.

    Attributes
    ----------
    rtols : tolerance sequence; atol = rtol x (problem atol / problem rtol).
    reference_rtol : the problem's rtol is checked against this one.
    tolerance_limit : largest relative change of the measuring time (0.5 %: half the 1 % to
        which the verification of an optimum must agree, and 10x the difference measured
        between rtol 1e-6 and 1e-9 on the prototype, 5e-4).
    cells_per_volume, cells_pipe : grid sequences (the finest is the reference).
    grid_rtol : tolerance of the grid studies (tight, so that the discretisation error shows).
    grid_limit : largest relative measuring-time difference of the problem's grid to the finest
        (3 %).
    transient_window_s, transient_dp_limit_pa : the start-up transient (the valve closes and the
        piston settles on its gas springs) and the largest |dp| difference of the problem's grid to
        the finest there (2 Pa: half the optimiser's default margin).
    settings_cells, settings_output_steps_s : grids and output steps of the settings study.
    settings_high_order_cells : grids run with BDF order 5 (CVODES' default) for comparison.
    settings_limit : largest relative spread of measuring times over the output steps (0.5 %,
        as for the tolerance).
    voltages_v : Fig. 6 voltages.
    velocity_margin_m_per_s : smallest rise of the peak velocity per voltage step, and of the
        end velocity per step where eq. 16 sets the end thrust (5 mm/s: about 10x the largest
        velocity difference between rtol 1e-6 and 1e-10 over a run, 0.5 mm/s on the prototype).
    velocity_noise_m_per_s : the end velocity counts as not falling with the voltage if no step
        lowers it by more than this (1 mm/s: twice that numerical difference).
    min_law_voltages : fewest voltages whose run ends below the thrust limit for "the end
        velocity rises" to say anything (3: two steps, the baseline among them).
    start_up_tolerance : largest relative spread over the voltages of the time the piston needs
        to reach half the gas velocity (2 %: "the acceleration is the same", Fig. 6; the
        numerical spread is 0.03 %, and without the inverter's current limit the V/f law
        spreads it by 18 % over 1.5 .. 2.5 V).
    rise_times_s : Fig. 7 inverter rise times; start_up_margin : smallest relative increase,
        per shorter rise time, of the mean acceleration from release to half the gas velocity
        (2 %: 50x its numerical spread over rtol 1e-6 / 1e-9 and output steps 0.5 .. 10 ms,
        <= 0.04 % on the prototype); end_velocity_tolerance_m_per_s : largest spread of end
        velocities (1 mm/s, 0.15 % of the gas velocity).
    flows_m3_per_h, flow_voltage_v, dp_window_s : Fig. 8 flows at one voltage and the window
        of the mean dp; dp_margin_pa : |mean dp| up to it counts as "near zero" (half the band).
    settle_after_s, settle_bound_m_per_s : after this time every perturbed start must be within
        this velocity of the reference run (1 s after the motor takes over; 0.3 % of the gas
        velocity); initial_limit : relative measuring-time difference (0.5 %).
    solver_limit : relative measuring-time difference between CVODES and scipy Radau (0.5 %).
    law_changes : the law sensitivities reported by the ``laws`` study: (label, key, factor)
        applied to the problem's value.
    quick : the plan of ``fcopt verify --quick``.
    """

    rtols: tuple[float, ...] = (1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10)
    reference_rtol: float = 1e-9
    tolerance_limit: float = 0.005
    cells_per_volume: tuple[int, ...] = (4, 8, 16, 32)
    cells_pipe: tuple[int, ...] = (2, 4, 8, 16)
    grid_rtol: float = 1e-8
    grid_limit: float = 0.03
    transient_window_s: tuple[float, float] = (0.6, 1.3)
    transient_dp_limit_pa: float = 2.0
    settings_cells: tuple[int, ...] = (8, 16, 32)
    settings_output_steps_s: tuple[float, ...] = (0.0005, 0.002, 0.01)
    settings_high_order_cells: tuple[int, ...] = (8, 16)
    settings_limit: float = 0.005
    voltages_v: tuple[float, ...] = (1.5, 1.75, 1.95, 2.25, 2.5)
    velocity_margin_m_per_s: float = 0.005
    velocity_noise_m_per_s: float = 0.001
    min_law_voltages: int = 3
    start_up_tolerance: float = 0.02
    rise_times_s: tuple[float, ...] = (0.1, 0.264, 0.5, 1.0)
    start_up_margin: float = 0.02
    end_velocity_tolerance_m_per_s: float = 1e-3
    flows_m3_per_h: tuple[float, ...] = (55.0, 65.0, 90.0, 116.0, 140.0)
    flow_voltage_v: float = 1.25
    dp_window_s: tuple[float, float] = (2.0, 7.0)
    dp_margin_pa: float = 25.0
    settle_after_s: float = 1.5
    settle_bound_m_per_s: float = 2e-3
    initial_limit: float = 0.005
    solver_limit: float = 0.005
    law_changes: tuple[tuple[str, str, float], ...] = (
        ("leakage a, b x2", "leakage", 2.0), ("leakage a, b x0.5", "leakage", 0.5),
        ("cable mass +10 %", "cable.mass_kg", 1.1), ("cable mass -10 %", "cable.mass_kg", 0.9),
        ("v_S +1 %", "motor.sync_velocity_m_per_s_v", 1.01), ("v_S -1 %", "motor.sync_velocity_m_per_s_v", 0.99),
        ("c +2 %", "motor.current_per_volt_a_per_v", 1.02), ("c -2 %", "motor.current_per_volt_a_per_v", 0.98),
        ("c_R +10 %", "piston.rolling_coefficient", 1.1), ("c_R -10 %", "piston.rolling_coefficient", 0.9),
        ("thrust limit +10 %", "motor.max_force_n", 1.1), ("thrust limit -10 %", "motor.max_force_n", 0.9),
        ("meter zeta x2", "upstream.meter_zeta", 2.0))
    quick: bool = False

    @classmethod
    def for_problem(cls, problem: Problem, *, quick: bool = False) -> "VerificationPlan":
        """The default plan for a problem.

        Voltages are the baseline + (-0.45, -0.2, 0, +0.3, +0.55) V inside the inverter range
        (1.5 .. 2.5 V for the prototype's 1.95 V); rise times 0.1, 0.5, 1.0 s and the problem's.
        ``quick`` drops the 32-cell grid, rtol 1e-10 and the BDF-order-5 runs.
        """
        inv = problem.inverter
        u0 = problem.baseline.voltage_v
        volts = sorted({round(min(max(u0 + d, inv.min_voltage_v), inv.max_voltage_v), 6)
                        for d in (-0.45, -0.2, 0.0, 0.3, 0.55)})
        rises = tuple(sorted({0.1, 0.5, 1.0, problem.motor.ramp_rise_time_s}))
        flow_u = min(max(cls.flow_voltage_v, inv.min_voltage_v), inv.max_voltage_v)
        plan = cls(voltages_v=tuple(volts), rise_times_s=rises, flow_voltage_v=flow_u, quick=quick)
        if quick:
            plan = replace(plan, rtols=tuple(r for r in plan.rtols if r >= plan.reference_rtol),
                           cells_per_volume=tuple(n for n in plan.cells_per_volume if n < 32),
                           settings_cells=tuple(n for n in plan.settings_cells if n < 32),
                           settings_high_order_cells=())
        return plan


__all__ = ["VerificationPlan"]
