"""The project's exception tree.

Every error dynid raises derives from :class:`DynidError`. The command-line
tools map :class:`InputError` (and its subclasses) to one clear sentence and
exit status 2; any other :class:`DynidError` to one sentence and exit status 1.
Foreign exceptions are re-raised with ``from`` so the cause is kept.

``drivers`` and ``daq`` add their own subclasses (``drivers.errors``,
``daq.errors``); this module lives in ``ident`` because ``ident`` must not
import the other two packages, while they may import it.
"""

from __future__ import annotations


class DynidError(Exception):
    """Root of every error raised by dynid."""


class InputError(DynidError):
    """Bad input from the user: a malformed file, a wrong unit, a missing column, a bad flag.

    The message is one sentence that names the file (and column/row where it applies).
    """


class SessionError(InputError):
    """A session file breaks ``dynid.session/1``."""


class ResultError(InputError):
    """A result file breaks ``dynid.result/1``."""


class ConfigError(InputError):
    """A configuration file or value is invalid."""


class ModelError(InputError):
    """A robot model (URDF) cannot be loaded or does not fit the data."""


class IdentificationError(DynidError):
    """The identification cannot proceed (e.g. the data do not excite the base parameters)."""


class TimeBaseError(SessionError):
    """A session's time base is too broken to identify from (see :mod:`ident.session.scan`)."""
