"""Type, finiteness and range of ``ident``'s settings, and the work they imply.

``ident run`` takes settings from flags, the environment and a TOML file (which can
spell ``nan`` and ``inf``); before any file is read each value is checked here
against its field's declared type (a finite number for ``float`` fields, a whole
number for ``int`` fields, ``true``/``false`` for ``bool`` ones), and the GA's work
against the bounds below. A value outside them is a :class:`ident.errors.ConfigError`
(exit status 2, one sentence); the classes' own ``__post_init__`` checks the rest.
"""

from __future__ import annotations

import math
from dataclasses import fields
from typing import Any

from ident.errors import ConfigError

__all__ = ["MAX_GA_EVALUATIONS", "check_ga_work", "check_setting_types"]

#: population x generations of one WLS-GA run (the default is 60 x 120 = 7200)
MAX_GA_EVALUATIONS = 2_000_000


def check_setting_types(cls: type, values: dict[str, Any], where: str) -> None:
    """Refuse a value whose type does not fit the dataclass field it is meant for."""
    types = {f.name: str(f.type) for f in fields(cls)}
    for name, v in values.items():
        declared = types.get(name, "")
        kinds = {part.strip() for part in declared.split("|")}
        if v is None and "None" in kinds:
            continue
        if "bool" in kinds:
            if not isinstance(v, bool):
                raise ConfigError(f"{where}: {name} must be true or false, not {v!r}.")
        elif "int" in kinds and "float" not in kinds:
            if isinstance(v, bool) or not isinstance(v, int):
                raise ConfigError(f"{where}: {name} must be a whole number, not {v!r}.")
        elif "float" in kinds:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ConfigError(f"{where}: {name} must be a number, not {v!r}.")
            if not math.isfinite(v):
                raise ConfigError(f"{where}: {name} must be a finite number, not {v!r}.")


def check_ga_work(ga: Any) -> None:
    """Bound the GA's work: population x generations (GASettings checks each)."""
    pop, gens = int(ga.population), int(ga.generations)
    if pop * gens > MAX_GA_EVALUATIONS:
        raise ConfigError(
            f"GA settings: population {pop} x generations {gens} = {pop * gens} "
            f"evaluations, more than {MAX_GA_EVALUATIONS}."
        )
