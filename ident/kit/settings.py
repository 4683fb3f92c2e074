"""The one settings layer of ``daq`` and ``ident``: a TOML file, ``DYNID_*`` environment
variables and command-line flags, in rising precedence (flags > environment > file >
defaults).

Each command keeps its own keys and typed, frozen settings (:mod:`daq.config`,
:mod:`ident.config`); what they share is here: reading the TOML file with one-sentence
errors (:func:`read_toml`), and turning the environment and the flags into overrides of
dotted keys (``"cell.rate_hz"``, ``"preprocess.cutoff_hz"``) in the order they apply
(:func:`overrides`; the last wins). Environment variables all start with
:data:`ENV_PREFIX`; an empty one counts as unset, and so does a flag whose value is
``None``.
"""

from __future__ import annotations

import os
import tomllib
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ident.errors import ConfigError

__all__ = ["ENV_PREFIX", "Override", "nested", "overrides", "read_toml"]

#: every settings variable of dynid starts with this
ENV_PREFIX = "DYNID_"


@dataclass(frozen=True)
class Override:
    """One value from the environment or the command line for a dotted settings key."""

    key: str  #: ``"section.field"``
    value: Any  #: as given (a string from the environment unless parsed)
    origin: str  #: ``"environment variable DYNID_..."`` or ``"the command line"``


def read_toml(path: str | os.PathLike[str], what: str,
              error: type[ConfigError] = ConfigError) -> dict[str, Any]:
    """The parsed TOML file ``path``; ``what`` names it in the one-sentence ``error``
    (``"configuration file"``, ``"settings file"``)."""
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise error(f"{p}: {what} does not exist.") from None
    except IsADirectoryError:
        raise error(f"{p}: is a folder, not a {what}.") from None
    except OSError as exc:
        raise error(f"{p}: cannot read the {what} ({exc.strerror or exc}).") from exc
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{p}: not valid TOML ({exc}).") from exc
    except UnicodeDecodeError:
        raise error(f"{p}: the {what} is not UTF-8 text.") from None


def overrides(
    env_vars: Mapping[str, str],
    env: Mapping[str, str] | None = None,
    flags: Mapping[str, Any] | None = None,
    *,
    parse: Mapping[str, Callable[[str], Any]] | None = None,
    error: type[ConfigError] = ConfigError,
) -> list[Override]:
    """The environment's, then the flags' values, in the order they apply (last wins).

    ``env_vars``: variable -> dotted key (every name starts with :data:`ENV_PREFIX`);
    ``env``: the environment (default ``os.environ``); ``flags``: dotted key -> value;
    ``parse``: dotted key -> type for environment values to convert here (a value that
    does not convert raises ``error`` naming the variable); others stay strings for the
    caller's typed reader.
    """
    environ = os.environ if env is None else env
    out: list[Override] = []
    for var, key in env_vars.items():
        if not var.startswith(ENV_PREFIX):
            raise ValueError(f"settings variable {var} does not start with {ENV_PREFIX}")
        text = environ.get(var)
        if not text:
            continue
        value: Any = text
        conv = (parse or {}).get(key)
        if conv is not None:
            try:
                value = conv(text)
            except ValueError as exc:
                raise error(f"environment variable {var}={text!r} is not a "
                            f"{getattr(conv, '__name__', 'valid value')}.") from exc
        out.append(Override(key, value, f"environment variable {var}"))
    out += [Override(k, v, "the command line") for k, v in (flags or {}).items() if v is not None]
    return out


def nested(items: Iterable[Override]) -> dict[str, dict[str, Any]]:
    """``{section: {field: value}}`` of dotted overrides, later ones winning."""
    out: dict[str, dict[str, Any]] = {}
    for o in items:
        section, _, name = o.key.partition(".")
        out.setdefault(section, {})[name] = o.value
    return out
