"""Media by name: the built-in gases of fcopt."""

from __future__ import annotations

import functools
from importlib import resources

from fcopt.errors import InputError
from fcopt.media.base import Medium
from fcopt.media.helmholtz import HelmholtzGas
from fcopt.media.ideal_gas import ideal_air

#: Valid names for :func:`get_medium`.
MEDIUM_NAMES: tuple[str, ...] = ("air", "methane", "natural-gas-typical")

# Real gases whose coefficients live in fcopt/data/<file>.
_SURROGATE_FILES = {
    "methane": "methane.json",
    "natural-gas-typical": "natural-gas-typical.json",
}


def surrogate_path(name: str):
    """Path (importlib Traversable) of the coefficient file of a built-in real gas."""
    if name not in _SURROGATE_FILES:
        raise InputError(f"surrogate_path: name {name!r} has no coefficient file; valid: {sorted(_SURROGATE_FILES)}")
    return resources.files("fcopt").joinpath("data", _SURROGATE_FILES[name])


@functools.cache
def _load(name: str) -> Medium:
    if name == "air":
        return ideal_air()
    with resources.as_file(surrogate_path(name)) as path:
        return HelmholtzGas.from_json(path)


def get_medium(name: str) -> Medium:
    """Return the built-in medium ``name`` (one of :data:`MEDIUM_NAMES`).

    Media are immutable, so one shared instance per name is returned.
    """
    if not isinstance(name, str) or name not in MEDIUM_NAMES:
        raise InputError(f"medium name {name!r} is unknown; valid names: {', '.join(MEDIUM_NAMES)}")
    return _load(name)
