"""Re-derive the prototype's motor coefficients c, I_S and v_S (docs/model.md).

Targets, from the paper: a 2.5 s measuring window at 116 m3/h and 1.95 V (Fig. 10), and a
mean dp of 0 Pa over 2-7 s at 65 m3/h and 1.25 V (Fig. 8, 11). Everything else is held at the
values in problems/prototype-116.toml. Run from the repository root:

    python tools/calibrate_prototype.py

It prints the coefficients; the problem files hold them rounded to four digits.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.optimize import minimize

from fcopt.plant import build_plant
from fcopt.problem import load_problem
from fcopt.simulate import simulate_problem

ROOT = Path(__file__).resolve().parents[1]
KEYS = ("motor.current_per_volt_a_per_v", "motor.magnetizing_current_a", "motor.sync_velocity_m_per_s_v")


def main() -> None:
    p116 = load_problem(ROOT / "problems" / "prototype-116.toml")
    p065 = load_problem(ROOT / "problems" / "prototype-065.toml")
    plant116, plant065 = build_plant(p116), build_plant(p065)

    def runs(z):
        values = dict(zip(KEYS, z))
        a, b = p116.replace(**values), p065.replace(**values)
        r1 = simulate_problem(a, plant=plant116, p=plant116.parameters(a))
        r2 = simulate_problem(b, plant=plant065, p=plant065.parameters(b))
        t, dp = r2.trajectory.t_s, r2.trajectory["dp_pa"]
        mask = (t > 2.0) & (t < 7.0)
        return r1.window.duration_s, float(dp[mask].mean())

    def objective(z):
        c, i_s, _ = z
        if i_s < 0 or c * p116.inverter.min_voltage_v <= i_s:
            return 1e3
        band, mean_dp = runs(z)
        return (band - 2.5) ** 2 + (mean_dp / 25.0) ** 2

    z0 = np.array([p116.get(k) for k in KEYS])
    res = minimize(objective, z0, method="Nelder-Mead", options={"xatol": 1e-4, "fatol": 1e-6, "maxiter": 200})
    band, mean_dp = runs(res.x)
    for key, value in zip(KEYS, res.x):
        print(f"{key} = {value:.4f}")
    print(f"baseline band at 116 m3/h: {band:.3f} s; mean dp at 65 m3/h over 2-7 s: {mean_dp:.2f} Pa")


if __name__ == "__main__":
    main()
