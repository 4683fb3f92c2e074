"""Session files (``dynid.session/1``): reading, writing, streaming, and their time base.

- :mod:`~ident.session.files`: :func:`read_session`, :func:`write_session`, :class:`Session`;
- :mod:`~ident.session.rules`: the contract's rules both readers apply;
- :mod:`~ident.session.stream`: :func:`open_session`, the streaming reader;
- :mod:`~ident.session.stats`: exact statistics in a few streamed passes;
- :mod:`~ident.session.timebase`, :mod:`~ident.session.scan`,
  :mod:`~ident.session.timebase_record`: the time base checked and repaired;
- :mod:`~ident.session.quality`: data-quality thresholds and their warnings.

The public names are handed on lazily: ``from ident.session import read_session``.
"""

from __future__ import annotations

from ident.kit.lazy import lazy_exports

__all__ = ["SESSION_FORMAT", "Session", "SessionFile", "open_session", "read_session",
           "write_session"]

__getattr__, __dir__ = lazy_exports(__name__, {
    "SESSION_FORMAT": "ident.session.rules",
    "Session": "ident.session.files",
    "read_session": "ident.session.files",
    "write_session": "ident.session.files",
    "SessionFile": "ident.session.stream",
    "open_session": "ident.session.stream",
})
