"""Cases of a study: a problem with overrides, and the key that identifies a computed case.

A case is resolved against a base problem (``with_values``), so it is validated by the same
schema as ``--set``. Its key is the SHA-256 of the resolved values (every section but
``[meta]``), the task's description and a fingerprint of fcopt's source: two cases with the
same values share one row of a study's store however they were written, and a changed model
never reuses a stale result.
"""

from __future__ import annotations

import functools
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from fcopt.problem import Problem, with_values

#: Version of the case-key recipe (part of every key).
KEY_FORMAT = 1

#: Parts of the package that only present results; changing them does not change a case.
_PRESENTATION = ("commands", "cli.py", "plots.py", "plots_fit.py", "plots_studies.py", "plots_envelope.py",
                 "plots_robust.py", "plots_calibration.py", "plots_verification.py")


@functools.lru_cache(maxsize=1)
def code_fingerprint() -> str:
    """SHA-256 over fcopt's source and data files, without the CLI and plotting modules."""
    import fcopt

    root = Path(fcopt.__file__).resolve().parent
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*")):
        rel = path.relative_to(root).as_posix()
        if not path.is_file() or path.suffix not in (".py", ".json", ".toml") or rel.split("/")[0] in _PRESENTATION:
            continue
        digest.update(rel.encode())
        digest.update(b"\0")
        digest.update(path.read_bytes())
        digest.update(b"\0")
    return digest.hexdigest()


@dataclass(frozen=True)
class Case:
    """One case of a study: overrides of the base problem.

    Attributes
    ----------
    overrides : ``(("section.key", value), ...)``, applied in order.
    info : free labels for reports (a sensitivity's key and multiple, a sample's index); not
        part of the case's key.
    """

    overrides: tuple[tuple[str, Any], ...] = ()
    info: Mapping[str, Any] = field(default_factory=dict, compare=False, hash=False)

    @classmethod
    def of(cls, overrides: Mapping[str, Any] | None = None, **info: Any) -> "Case":
        """A case from a mapping of overrides, with labels."""
        return cls(tuple((overrides or {}).items()), info)

    def resolve(self, base: Problem, origin: str = "case") -> Problem:
        """The problem of this case (raises :class:`fcopt.errors.ProblemFileError` if invalid)."""
        return with_values(base, dict(self.overrides), origin=origin) if self.overrides else base

    def label(self) -> str:
        """``key=value, ...`` for messages."""
        return ", ".join(f"{k}={v!r}" for k, v in self.overrides) or "base problem"


def canonical_json(value: Any) -> str:
    """Deterministic JSON (sorted keys, floats by repr) for hashing."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=True)


def case_key(problem: Problem, task_spec: Mapping[str, Any]) -> str:
    """Key of a resolved case: SHA-256 of its values, the task and the code fingerprint."""
    values = {name: section for name, section in problem.to_dict().items() if name != "meta"}
    payload = {"format": KEY_FORMAT, "code": code_fingerprint(), "problem": values, "task": dict(task_spec)}
    return hashlib.sha256(canonical_json(payload).encode()).hexdigest()


__all__ = ["Case", "KEY_FORMAT", "canonical_json", "case_key", "code_fingerprint"]
