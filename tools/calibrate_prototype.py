"""Re-derive the prototype's motor coefficients (docs/model.md, "Motor law").

The motor law is eq. 16 with the current I = I_0 + c U, capped by the inverter's current limit
(thrust +-F_max) and scaled by its ramp r(t). Two members are compared:

* ``v-per-f`` (the problem files): a V/f inverter, I = c U, with the thrust limit F_max. While
  the limit binds, the start-up is the same at every voltage (Fig. 6) and a faster ramp
  accelerates harder (Fig. 7); near synchronism eq. 16 holds and higher voltages run faster.
* ``constant-current``: one current I = I_0 at every voltage and no binding limit: the
  thrust at standstill, alpha (I - I_S) v_S, is the same at every voltage.

For each, two coefficients are solved from two of the paper's figures, the others held:

* a mean dp of 0 Pa over 2-7 s at 65 m3/h and 1.25 V (Fig. 8: "almost zero after the
  acceleration"), which sets v_S;
* a 2.5 s band |dp| <= 50 Pa at 116 m3/h and 1.95 V (Fig. 14: "about 2.5 s", the paper's bare
  band definition), which sets c (v-per-f) or I_0 (constant-current); where the band cannot
  reach 2.5 s, the coefficient that gives the longest band.

The table then shows what else each reproduces: the peak acceleration at 1.5, 1.95 and 2.5 V
(Fig. 6), the peak and end velocities (Fig. 6: both rise with the voltage), the rms dp at
65 m3/h, and the best constant voltage at 116 m3/h under the bare band and under the valid
window (which sets what an optimised profile can gain).

Run from the repository root (a few minutes on 2 cores)::

    python tools/calibrate_prototype.py                              # the problem files' law
    python tools/calibrate_prototype.py --law v-per-f --max-force 30 40 60
    python tools/calibrate_prototype.py --law constant-current --cable 0.35 0.5
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from scipy.optimize import brentq, minimize_scalar

from fcopt.plant import build_plant
from fcopt.problem import BARE_BAND_LIMITS, load_problem
from fcopt.simulate import ConstantVoltage, simulate_problem

ROOT = Path(__file__).resolve().parents[1]


class Rig:
    """The paper's runs on one rig, with motor and cable coefficients as overrides."""

    def __init__(self, cells: int, law: str):
        grid = {"grid.cells_per_volume": cells}
        self.law = law
        self.p116 = load_problem(ROOT / "problems" / "prototype-116.toml").replace(**grid)
        self.p065 = load_problem(ROOT / "problems" / "prototype-065.toml").replace(**grid)
        self.plant116, self.plant065 = build_plant(self.p116), build_plant(self.p065)

    def values(self, x: float, v_s: float, cable_kg: float, max_force_n: float) -> dict:
        current = ({"motor.current_per_volt_a_per_v": x, "motor.current_base_a": 0.0} if self.law == "v-per-f"
                   else {"motor.current_per_volt_a_per_v": 0.0, "motor.current_base_a": x})
        return {**current, "motor.sync_velocity_m_per_s_v": v_s, "cable.mass_kg": cable_kg,
                "motor.max_force_n": max_force_n}

    def run(self, which: str, values: dict, voltage_v: float, bare: bool = True):
        base, plant = (self.p116, self.plant116) if which == "116" else (self.p065, self.plant065)
        prob = base.replace(**values, **(BARE_BAND_LIMITS if bare else {}))
        return simulate_problem(prob, ConstantVoltage(voltage_v), plant=plant, p=plant.parameters(prob))

    def dp_065(self, values) -> tuple[float, float]:
        tr = self.run("065", values, 1.25).trajectory
        dp = tr["dp_pa"][(tr.t_s > 2.0) & (tr.t_s < 7.0)]
        return float(dp.mean()), float(np.sqrt(np.mean(dp ** 2)))

    def solve(self, cable_kg: float, max_force_n: float, x_range: tuple[float, float]) -> tuple[float, float]:
        """(x, v_S): v_S from the 65 m3/h condition, x (c or I_0) from the 116 m3/h band."""
        def v_s_for(x):
            return brentq(lambda vs: self.dp_065(self.values(x, vs, cable_kg, max_force_n))[0], 0.25, 2.0,
                          xtol=1e-6)

        def band(x):
            return self.run("116", self.values(x, v_s_for(x), cable_kg, max_force_n), 1.95).window.duration_s - 2.5

        # the band has a maximum in x (a stiffer motor holds dp longer until it overshoots the
        # gas at the start): take the root on the soft side of it, or the maximum if it stays
        # below 2.5 s
        peak = minimize_scalar(lambda xx: -band(xx), bounds=x_range, method="bounded",
                               options={"xatol": 1e-4})
        x = brentq(band, x_range[0], peak.x, xtol=1e-5) if -peak.fun >= 0.0 and band(x_range[0]) < 0 else peak.x
        return x, v_s_for(x)

    def figures(self, values) -> dict:
        out = {}
        for u in (1.5, 1.95, 2.5):
            tr = self.run("116", values, u).trajectory
            t, k = np.unique(tr.t_s, return_index=True)
            v = tr["v_m_per_s"][k]
            out[u] = (float(np.max(np.gradient(v, t))), float(v.max()), float(v[-1]))
        grid = np.round(np.arange(1.2, 3.001, 0.05), 3)
        bare = [self.run("116", values, u).window.duration_s for u in grid]
        valid = [self.run("116", values, u, bare=False).window.duration_s for u in grid]
        out["best_bare"] = (max(bare), float(grid[int(np.argmax(bare))]))
        out["best_valid"] = (max(valid), float(grid[int(np.argmax(valid))]))
        return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--law", choices=("v-per-f", "constant-current"), default="v-per-f")
    parser.add_argument("--cable", type=float, nargs="*", default=None, help="cable masses m_C / kg")
    parser.add_argument("--max-force", type=float, nargs="*", default=None, help="thrust limits F_max / N")
    parser.add_argument("--cells", type=int, default=8, help="cells per cylinder volume (the problems' grid)")
    args = parser.parse_args()
    rig = Rig(args.cells, args.law)
    m = rig.p116.motor
    cables = args.cable or [rig.p116.cable.mass_kg if args.law == "v-per-f" else 0.5]
    forces = args.max_force or [m.max_force_n if args.law == "v-per-f" else 1e4]
    # brackets of the 116 m3/h band in c (A/V) or I_0 (A); v_S is bracketed in 0.25-2 m/(s V)
    x_range = (4.3, 5.5) if args.law == "v-per-f" else (m.magnetizing_current_a + 0.25, m.magnetizing_current_a + 1.0)
    name = "current_per_volt_a_per_v" if args.law == "v-per-f" else "current_base_a"
    print(f"law {args.law}, {args.cells} cells per volume; peak acceleration / peak velocity / end velocity at "
          "1.5, 1.95, 2.5 V (116 m3/h); best constant voltage at 116 m3/h, bare band and valid window")
    for cable in cables:
        for fmax in forces:
            x, v_s = rig.solve(cable, fmax, x_range)
            values = rig.values(x, v_s, cable, fmax)
            mean, rms = rig.dp_065(values)
            band = rig.run("116", values, 1.95).window.duration_s
            f = rig.figures(values)
            acc = " ".join(f"{f[u][0]:.3f}" for u in (1.5, 1.95, 2.5))
            peak = " ".join(f"{f[u][1]:.4f}" for u in (1.5, 1.95, 2.5))
            end = " ".join(f"{f[u][2]:.4f}" for u in (1.5, 1.95, 2.5))
            print(f"cable {cable:g} kg, F_max {fmax:g} N: {name} = {x:.5f}, sync_velocity_m_per_s_v = {v_s:.6f}; "
                  f"band 116 {band:.4f} s; dp 65 mean {mean:+.3f} Pa rms {rms:.1f} Pa")
            print(f"    acceleration {acc} m/s2; peak velocity {peak} m/s; end velocity {end} m/s")
            print(f"    best constant: bare band {f['best_bare'][0]:.3f} s at {f['best_bare'][1]:.2f} V, "
                  f"valid window {f['best_valid'][0]:.3f} s at {f['best_valid'][1]:.2f} V", flush=True)


if __name__ == "__main__":
    main()
