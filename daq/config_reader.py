"""Typed access to one table of the cell configuration: :class:`TableReader`.

Every check raises :class:`~daq.errors.ConfigError` with one sentence naming the file and
the dotted key (``cell.rate_hz``), which ``daq`` prints and exits 2 on.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from daq.errors import ConfigError

__all__ = ["TableReader"]


class TableReader:
    """Typed access to one TOML table, raising ConfigError that names file and key."""

    def __init__(self, file: Path, prefix: str, table: Mapping[str, Any]) -> None:
        self.file = file
        self.prefix = prefix
        self.table = table

    def key(self, name: str) -> str:
        return f"{self.prefix}.{name}" if self.prefix else name

    def fail(self, name: str, what: str) -> ConfigError:
        return ConfigError(f"{self.file}: key '{self.key(name)}' {what}.")

    def has(self, name: str) -> bool:
        return name in self.table

    def raw(self, name: str) -> Any:
        if name not in self.table:
            raise self.fail(name, "is missing")
        return self.table[name]

    def string(self, name: str, default: str | None = None) -> str:
        if name not in self.table and default is not None:
            return default
        v = self.raw(name)
        if not isinstance(v, str) or not v:
            raise self.fail(name, f"must be a non-empty string, not {v!r}")
        return v

    def _value(self, name: str, default: Any, parse: Callable[[str], Any],
               kinds: type | tuple[type, ...], what: str) -> Any:
        """The value of ``name`` (``default`` when absent, unless None): a string (from the
        environment or a flag) parsed with ``parse``, anything else one of ``kinds``
        (never a bool); else one sentence saying it must be ``what``."""
        v = default if name not in self.table and default is not None else self.raw(name)
        if isinstance(v, str):
            try:
                v = parse(v.strip())
            except ValueError:
                raise self.fail(name, f"must be {what}, not {v!r}") from None
        if isinstance(v, bool) or not isinstance(v, kinds):
            raise self.fail(name, f"must be {what}, not {v!r}")
        return v

    def integer(self, name: str, default: int | None = None, *, minimum: int | None = None) -> int:
        v: int = self._value(name, default, int, int, "an integer")
        if minimum is not None and v < minimum:
            raise self.fail(name, f"must be at least {minimum}, not {v}")
        return v

    def number(
        self,
        name: str,
        default: float | None = None,
        *,
        positive: bool = False,
        nonneg: bool = False,
        at_most: float | None = None,
    ) -> float:
        v = float(self._value(name, default, float, (int, float), "a number"))
        if not math.isfinite(v):
            raise self.fail(name, f"must be finite, not {v}")
        if positive and v <= 0:
            raise self.fail(name, f"must be positive, not {v}")
        if nonneg and v < 0:
            raise self.fail(name, f"must not be negative, not {v}")
        if at_most is not None and v > at_most:
            raise self.fail(name, f"must be at most {at_most}, not {v}")
        return v

    def optional_number(self, name: str, *, positive: bool = False) -> float | None:
        if name not in self.table:
            return None
        return self.number(name, positive=positive)

    def path(self, name: str, base: Path, default: str | None = None) -> Path:
        s = self.string(name, default)
        p = Path(s).expanduser()
        if not p.is_absolute():
            p = base / p
        if not p.is_file():
            raise self.fail(name, f"names a file that does not exist ({p})")
        return p.resolve()

    def unknown(self, allowed: tuple[str, ...]) -> None:
        for k in self.table:
            if k not in allowed:
                raise self.fail(k, "is unknown (allowed: " + ", ".join(allowed) + ")")
