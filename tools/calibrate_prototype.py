"""Re-derive the prototype's motor coefficients (docs/model.md, "Motor law").

The motor law is eq. 16 with one motor current I once the inverter's ramp is complete, so the
thrust at standstill, alpha (I - I_S) v_S, is the same at every control voltage (the paper's
Fig. 6). Only K = alpha (I - I_S) and v_S enter the law; alpha and I_S are held and I is
solved for. For a given cable mass m_C (eq. 15), K and v_S are solved from two of the paper's
figures:

* a mean dp of 0 Pa over 2-7 s at 65 m3/h and 1.25 V (Fig. 8, 11: "almost zero after the
  acceleration");
* a 2.5 s window |dp| <= 50 Pa at 116 m3/h and 1.95 V (Fig. 14: "about 2.5 s"), with the
  paper's bare dp-band definition of the window.

Why the cable mass is part of it: at dp = 0 the motor force balances the resistance, and
K (v_S - v/U) differs between the two runs by K x (0.656/1.95 - 0.368/1.25) = 0.042 K. With the
dp near 0 at 65 m3/h, the 116 m3/h run sits at dp ~ 0.042 K / A_piston plus the cable's
creep; a 2.5 s band then needs a soft motor (K ~ 35-55 N s V/m) and a light cable. The table
printed for several cable masses shows the family; the problem files use ``--cable 0.5``.

Run from the repository root (about 2-4 min on 2 cores)::

    python tools/calibrate_prototype.py            # the family for several cable masses
    python tools/calibrate_prototype.py --cable 0.5
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from scipy.optimize import brentq

from fcopt.plant import build_plant
from fcopt.problem import load_problem
from fcopt.simulate import ConstantVoltage, simulate_problem

ROOT = Path(__file__).resolve().parents[1]
BARE_BAND = {"limits.max_valve_flow_fraction": 1.0, "limits.meter_flow_tolerance": 1.0,
             "limits.max_leak_fraction": 1.0}


class Rig:
    """The two paper runs on one rig, with the motor and cable coefficients as overrides."""

    def __init__(self, cells: int):
        grid = {"grid.cells_per_volume": cells}
        self.p116 = load_problem(ROOT / "problems" / "prototype-116.toml").replace(**grid, **BARE_BAND)
        self.p065 = load_problem(ROOT / "problems" / "prototype-065.toml").replace(**grid, **BARE_BAND)
        self.plant116, self.plant065 = build_plant(self.p116), build_plant(self.p065)

    def values(self, k: float, v_s: float, cable_kg: float) -> dict:
        m = self.p116.motor
        return {"motor.current_a": m.magnetizing_current_a + k / m.alpha_n_s_v_per_m_a,
                "motor.sync_velocity_m_per_s_v": v_s, "cable.mass_kg": cable_kg}

    def mean_dp_065(self, k, v_s, cable_kg) -> tuple[float, float]:
        prob = self.p065.replace(**self.values(k, v_s, cable_kg))
        tr = simulate_problem(prob, ConstantVoltage(1.25), plant=self.plant065,
                              p=self.plant065.parameters(prob)).trajectory
        mask = (tr.t_s > 2.0) & (tr.t_s < 7.0)
        dp = tr["dp_pa"][mask]
        return float(dp.mean()), float(np.sqrt(np.mean(dp ** 2)))

    def band_116(self, k, v_s, cable_kg) -> float:
        prob = self.p116.replace(**self.values(k, v_s, cable_kg))
        return simulate_problem(prob, ConstantVoltage(1.95), plant=self.plant116,
                                p=self.plant116.parameters(prob)).window.duration_s

    def solve(self, cable_kg: float) -> tuple[float, float]:
        """(K, v_S) for a cable mass: v_S from the 65 m3/h condition, K from the 116 m3/h band."""
        def v_s_for(k):
            return brentq(lambda vs: self.mean_dp_065(k, vs, cable_kg)[0], 0.30, 1.2, xtol=1e-6)

        k = brentq(lambda kk: self.band_116(kk, v_s_for(kk), cable_kg) - 2.5, 10.0, 150.0, xtol=1e-3)
        return k, v_s_for(k)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cable", type=float, nargs="*", default=[0.2, 0.35, 0.5, 0.6])
    parser.add_argument("--cells", type=int, default=8, help="cells per cylinder volume (the problems' grid)")
    args = parser.parse_args()
    rig = Rig(args.cells)
    alpha = rig.p116.motor.alpha_n_s_v_per_m_a
    print("cable_kg  K_n_s_v_per_m  current_a  v_s_m_per_s_v  standstill_thrust_n  band_116_s  "
          "mean_dp_065_pa  rms_dp_065_pa")
    for cable in args.cable:
        k, v_s = rig.solve(cable)
        mean, rms = rig.mean_dp_065(k, v_s, cable)
        current = rig.p116.motor.magnetizing_current_a + k / alpha
        print(f"{cable:8.3f}  {k:13.4f}  {current:9.5f}  {v_s:13.6f}  {k * v_s:19.2f}  "
              f"{rig.band_116(k, v_s, cable):10.4f}  {mean:14.3f}  {rms:13.2f}")


if __name__ == "__main__":
    main()
