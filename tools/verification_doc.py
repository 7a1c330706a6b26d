"""The measured part of docs/verification.md: the full report of prototype-116 and the other problem files.

Runs ``fcopt verify`` in the library (the full plan on ``problems/prototype-116.toml``, the quick
plan on the other bundled problem files) and replaces two marked blocks of docs/verification.md:

* between ``<!-- verify-report:begin -->`` and ``<!-- verify-report:end -->``: the report of
  prototype-116 exactly as ``verification.md`` of its result folder (headings one level down),
  with the versions and the machine it was measured on;
* between ``<!-- verify-others:begin -->`` and ``<!-- verify-others:end -->``: for every other
  problem file the verdict and each failing check with its statement.

Run: ``python tools/verification_doc.py [--write]`` (about 2 min on 2 cores); without
``--write`` it prints the blocks.
"""

from __future__ import annotations

import argparse
import os
import platform
from pathlib import Path

from fcopt import __version__
from fcopt.problem import load_problem
from fcopt.studies import run_verification

from docblock import replace_block  # tools/ is the script's own directory

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "verification.md"
REPORT = ("<!-- verify-report:begin -->", "<!-- verify-report:end -->")
OTHERS = ("<!-- verify-others:begin -->", "<!-- verify-others:end -->")
OTHER_PROBLEMS = ("prototype-065", "natural-gas-50bar")


def _machine() -> str:
    return (f"fcopt {__version__}, Python {platform.python_version()} on {platform.machine()} "
            f"({platform.system()}), 2 cores shared with other jobs")


def report_block() -> str:
    """The full report of prototype-116 (Markdown, headings at level 3)."""
    report = run_verification(load_problem("problems/prototype-116.toml"))
    body = report.markdown(heading_level=3)
    # the title is the section's own heading in the page
    body = body.split("\n", 2)[2]
    return (f"Output of `fcopt verify problems/prototype-116.toml` (its `verification.md`, figures "
            f"omitted), measured with {_machine()}.\n\n{body.strip()}\n")


def others_block() -> str:
    """Verdicts of the quick plan on the other problem files, with every failing check."""
    lines = []
    for name in OTHER_PROBLEMS:
        report = run_verification(load_problem(f"problems/{name}.toml"), quick=True)
        n, failed = len(report.checks), report.failed
        lines.append(f"- `{name}.toml` (`--quick`): {n - len(failed)}/{n} checks pass"
                     + ("." if not failed else ":"))
        for c in failed:
            lines.append(f"  - **FAIL** {c.name}: {c.statement}: {c.value:.3g} (limit {c.limit:.3g})")
    lines.append("")
    lines.append(f"Measured with {_machine()} by `python tools/verification_doc.py --write`.")
    return "\n".join(lines) + "\n"


def _replace(doc: str, markers: tuple[str, str], text: str) -> str:
    begin, end = markers
    return replace_block(doc, begin, end, f"{begin}\n{text}{end}", DOC)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help=f"replace the blocks in {DOC.relative_to(ROOT)}")
    args = ap.parse_args()
    os.chdir(ROOT)          # problem files named relative to the repository, as a user would
    report, others = report_block(), others_block()
    if not args.write:
        print(report)
        print(others)
        return
    doc = DOC.read_text(encoding="utf-8")
    doc = _replace(_replace(doc, REPORT, report), OTHERS, others)
    DOC.write_text(doc, encoding="utf-8")
    print(f"wrote {DOC}")


if __name__ == "__main__":
    main()
