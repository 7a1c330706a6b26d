"""Benchmark: reading and fitting large steady-state logs (motor and leakage).

A law is traced on one observation and mapped over the rows (CasADi ``Function.map``), so
the time and the memory of a fit should grow in proportion to the number of rows. This
script measures that in one run: for each log kind it fits a small log (the baseline,
``--baseline-rows``, default 1e5) and a large one (``--rows``, default 1e6), each in a fresh
subprocess so that its peak memory is its own, and prints per size

    bench_fit: kind=motor rows=1000000 read_s=... fit_s=... seconds=... peak_mb=... data_mb=...

(``seconds`` = read + fit; ``peak_mb`` = the child's peak resident memory while it reads and
fits; ``data_mb`` = the part above its memory after the imports, i.e. what the log and the
fit cost), then
per kind the ratios against the baseline of the same run

    bench_fit: kind=motor time_per_row_ratio=... memory_per_row_ratio=...

A ratio near or below 1 means linear scaling (the fixed costs of the small fit are amortised
over the large one); a ratio of 100 would mean quadratic growth. The logs are synthesised
from prototype-116 (``fcopt.fit.synthetic``, default noise) and written as CSV first (not
timed).

Run: ``python benchmarks/bench_fit.py [--rows N] [--baseline-rows N] [--kinds motor,leakage]``.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PROBLEM = ROOT / "problems" / "prototype-116.toml"


def _peak_mb() -> float:
    """Peak resident memory of this process (VmHWM, resettable on Linux; else ru_maxrss)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return float(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0      # kB on Linux


def _reset_peak() -> None:
    """Start the peak over from the current memory (Linux >= 4.0), so that a transient peak
    of the imports does not hide the memory of a small fit."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        pass


def write_log(kind: str, rows: int, path: Path) -> Path:
    """A synthetic log of ``rows`` rows (5 voltages for the motor, a dp sweep for the leakage)."""
    from fcopt.fit import synthetic
    from fcopt.problem import load_problem

    problem = load_problem(PROBLEM)
    if kind == "motor":
        log = synthetic.motor_log(problem, points_per_voltage=rows // 5, rng=1)
    elif kind == "leakage":
        log = synthetic.leakage_log(problem, dp_pa=np.linspace(2.0, 200.0, rows), rng=1)
    else:
        raise SystemExit(f"bench_fit: unknown kind {kind!r}")
    from fcopt.fit.logs import write_log as write_csv_log

    return write_csv_log(path, log.columns, comments=log.comments)


def child(kind: str, path: str) -> None:
    """Read and fit one log; print one JSON line with the timings and memory."""
    from fcopt.fit.lawfit import check_fit, fit_laws
    from fcopt.fit.logs import read_log
    from fcopt.problem import load_problem

    problem = load_problem(PROBLEM)
    _reset_peak()
    base = _peak_mb()
    t0 = time.perf_counter()
    log = read_log(path, kind)
    t1 = time.perf_counter()
    fits = fit_laws(kind, [log], problem)
    for fit in fits:
        check_fit(fit)
    t2 = time.perf_counter()
    peak = _peak_mb()
    print(json.dumps({"rows": log.n_rows, "read_s": t1 - t0, "fit_s": t2 - t1, "peak_mb": peak,
                      "data_mb": peak - base, "laws": [f.name for f in fits],
                      "nfev": [f.result.nfev for f in fits]}))


def measure(kind: str, rows: int, folder: Path) -> dict:
    path = write_log(kind, rows, folder / f"{kind}-{rows}.csv")
    out = subprocess.run([sys.executable, __file__, "--child", kind, str(path)], check=True, capture_output=True,
                         text=True)
    info = json.loads(out.stdout.strip().splitlines()[-1])
    info["seconds"] = info["read_s"] + info["fit_s"]
    print(f"bench_fit: kind={kind} rows={info['rows']} read_s={info['read_s']:.2f} fit_s={info['fit_s']:.2f} "
          f"seconds={info['seconds']:.2f} peak_mb={info['peak_mb']:.0f} data_mb={info['data_mb']:.0f} "
          f"laws={','.join(info['laws'])} nfev={','.join(map(str, info['nfev']))}", flush=True)
    return info


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=1_000_000)
    # 1e5, not 1e4: below ~1e5 rows a fit raises the peak memory by less than the
    # resolution of ru_maxrss after the imports, and fixed costs dominate the time
    ap.add_argument("--baseline-rows", type=int, default=100_000)
    ap.add_argument("--kinds", default="motor,leakage")
    ap.add_argument("--child", nargs=2, metavar=("KIND", "PATH"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        child(*args.child)
        return
    with tempfile.TemporaryDirectory(prefix="bench_fit-") as tmp:
        for kind in args.kinds.split(","):
            small = measure(kind, args.baseline_rows, Path(tmp))
            large = measure(kind, args.rows, Path(tmp))
            time_ratio = (large["seconds"] / large["rows"]) / (small["seconds"] / small["rows"])
            # memory above the imports (floored at 1 MB: a small log may not raise the peak)
            mem_ratio = (max(large["data_mb"], 1.0) / large["rows"]) / (max(small["data_mb"], 1.0) / small["rows"])
            print(f"bench_fit: kind={kind} rows={large['rows']} baseline_rows={small['rows']} "
                  f"time_per_row_ratio={time_ratio:.3f} memory_per_row_ratio={mem_ratio:.3f} "
                  f"seconds={large['seconds']:.2f} peak_mb={large['peak_mb']:.0f} "
                  f"bytes_per_row={large['data_mb'] * 2**20 / large['rows']:.0f}", flush=True)


if __name__ == "__main__":
    main()
