"""Print the NIST StRD validation table of fcopt.fit: matching digits per dataset and start.

Usage::

    python tools/nist_table.py                 # the repository's tests/data/nist-strd
    python tools/nist_table.py --no-polish     # trf alone, without the Gauss-Newton polish
    python tools/nist_table.py --markdown      # a table for docs/fit.md

Digits are ``-log10(|computed - certified| / |certified|)`` (lmfit's count, signed and not
rounded, capped at 15), minimised over the parameters of a dataset.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from fcopt.fit.nist import NIST_MODELS, fit_nist, matching_digits, read_strd

DEFAULT_DATA = Path(__file__).resolve().parents[1] / "tests" / "data" / "nist-strd"


def main(argv: list[str] | None = None) -> int:
    """Fit every dataset from both starts and print one row per fit; 1 if any fit failed."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA, help="folder of the StRD .dat files")
    parser.add_argument("--no-polish", action="store_true", help="skip the Gauss-Newton polish")
    parser.add_argument("--markdown", action="store_true", help="print a Markdown table")
    args = parser.parse_args(argv)

    header = ("dataset", "start", "digits values", "digits stderr", "digits RSS", "nfev", "success")
    if args.markdown:
        print("| " + " | ".join(header) + " |")
        print("|" + "|".join(" --- " for _ in header) + "|")
    else:
        print(f"{header[0]:<10} {header[1]:>5} {header[2]:>14} {header[3]:>14} {header[4]:>11} {header[5]:>6}  ok")
    failures = 0
    worst_values = worst_stderr = float("inf")
    started = time.perf_counter()
    for name in sorted(NIST_MODELS):
        data = read_strd(args.data / f"{name}.dat")
        for start in (1, 2):
            result = fit_nist(data, start, polish=not args.no_polish)
            dv = min(matching_digits(result.values[k], v) for k, v in data.certified_values.items())
            ds = min(matching_digits(result.stderr[k], v) for k, v in data.certified_stderr.items())
            dr = matching_digits(result.chisqr, data.residual_sum_of_squares)
            failures += not result.success
            worst_values, worst_stderr = min(worst_values, dv), min(worst_stderr, ds)
            if args.markdown:
                print(f"| {name} | {start} | {dv:.1f} | {ds:.1f} | {dr:.1f} | {result.nfev} | {result.success} |")
            else:
                print(f"{name:<10} {start:>5} {dv:>14.1f} {ds:>14.1f} {dr:>11.1f} {result.nfev:>6}  {result.success}")
    elapsed = time.perf_counter() - started
    print(
        f"\n{2 * len(NIST_MODELS)} fits in {elapsed:.1f} s; {failures} failed; "
        f"worst digits: values {worst_values:.1f}, stderr {worst_stderr:.1f}"
    )
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
