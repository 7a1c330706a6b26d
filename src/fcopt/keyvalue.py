"""The one parser of ``KEY=VALUE`` options: ``--set``, ``--start``, ``--sigma``, ``--noise``, ``--f-scale``.

Every message names the option and the text given and says what was expected, in one line.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Iterable
from typing import Any

from fcopt.errors import InputError

__all__ = ["parse_key_value", "parse_key_values"]


def parse_key_value(text: str, *, option: str, number: bool = False, default_key: str | None = None,
                    expected: str = "KEY=VALUE", error: type[InputError] = InputError) -> tuple[str, Any]:
    """Split ``KEY=VALUE`` at the first ``=`` and convert the value.

    Parameters
    ----------
    text : the option's argument.
    option : the option's name for messages (``--set``).
    number : convert the value to a finite float; otherwise it is read as a TOML literal
        (``4`` -> int, ``1e-3`` -> float, ``true``, ``"x"``), else kept as a bare string.
    default_key : key of a bare value without ``=`` (``--noise 2`` -> ``("scale", 2.0)``);
        None makes a bare value an error.
    expected : what the option takes, for messages.
    error : the error class (``ProblemFileError`` for problem keys).

    Returns
    -------
    (key, value)
    """
    if "=" in text:
        key, value = text.split("=", 1)
        key, value = key.strip(), value.strip()
        if not key:
            raise error(f"{option} {text!r}: expected {expected}, the key before '=' is empty")
    elif default_key is not None:
        key, value = default_key, text.strip()
    else:
        raise error(f"{option} {text!r}: expected {expected}")
    if number:
        try:
            parsed = float(value)
        except ValueError:
            raise error(f"{option} {text!r}: {value!r} is not a number (expected {expected})") from None
        if not math.isfinite(parsed):
            raise error(f"{option} {text!r}: expected a finite number, got {value!r}")
        return key, parsed
    try:
        return key, tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        return key, value


def parse_key_values(items: Iterable[str] | None, *, option: str, number: bool = False,
                     default_key: str | None = None, expected: str = "KEY=VALUE",
                     error: type[InputError] = InputError) -> dict[str, Any]:
    """Several ``KEY=VALUE`` arguments of a repeatable option as a dict; a key given twice is an error."""
    out: dict[str, Any] = {}
    for text in items or ():
        key, value = parse_key_value(text, option=option, number=number, default_key=default_key,
                                     expected=expected, error=error)
        if key in out:
            raise error(f"{option} {text!r}: {key} is given twice")
        out[key] = value
    return out
