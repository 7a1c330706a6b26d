"""The one edit every doc-regenerating tool makes: replace a marked block of a Markdown file."""

from __future__ import annotations

from pathlib import Path


def replace_block(doc: str, begin: str, end: str, block: str, where: Path | str) -> str:
    """``doc`` with everything from ``begin`` to ``end`` replaced by ``block`` (which carries the
    markers itself); ``where`` names the file in the error if a marker is missing."""
    if begin not in doc or end not in doc:
        raise SystemExit(f"{where}: markers {begin} and {end} not found")
    head, rest = doc.split(begin, 1)
    _, tail = rest.split(end, 1)
    return head + block + tail
