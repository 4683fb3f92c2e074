"""The journal's on-disk format: constants, the row phase, the file name and the schema.

A journal is one Arrow IPC *stream* file (``<out>.journal.arrows``). Its schema
message comes first and carries the JSON header under the schema metadata key
``dynid.journal`` (format :data:`JOURNAL_FORMAT`, joint names, rate, and the
session metadata the recorder will write); then record batches of
:attr:`daq.journal.JournalWriter.BATCH_SECONDS` of samples each follow. The end
marker (:data:`END_KEY`) and the start marker (:data:`START_KEY`) are empty batches
whose custom metadata holds a JSON object.

Columns (``i`` = 1..n): ``cycle`` (int64, SYNC counter), ``t_master`` (float64, s,
the master's clock as the drive cell reports it), ``phase`` (int8, :class:`Phase`),
``valid`` (bool), ``q_cmd{i}``, ``q{i}``, ``cur{i}``, ``tau{i}`` (float64, SI, NaN
when missing), ``enc{i}`` (int64, null when missing), ``status{i}`` (uint16, null
when missing); then ``t_latch`` (float64, s, the drives' own latch time, NaN when the
cell has none), ``t_bus`` (float64, s, the SYNC's echo stamp, NaN without
echoes) and the row flags ``stale`` and ``clipped`` (bool; False for samples
that lack them). A recording with torque feed-forward (the header's ``session`` holds a
``feedforward`` object) adds at the end ``tau_ff{i}`` (float64, N·m, the offset sent with
the row's setpoint) and ``ff_clipped{i}`` (bool) per joint (:data:`FF_FIELDS`).

The writer is :mod:`daq.journal`, the reader :mod:`daq.journal_read`; both import
these names from here, and :mod:`daq.journal` re-exports them.
"""

from __future__ import annotations

import json
import os
from enum import IntEnum
from pathlib import Path
from typing import Any

import pyarrow as pa

__all__ = [
    "CYCLE_KEY",
    "CYCLE_SYNC_SLOT",
    "END_KEY",
    "FF_FIELDS",
    "FLOAT_FIELDS",
    "HEADER_KEY",
    "JOURNAL_FORMAT",
    "JOURNAL_SUFFIX",
    "ROW_FLAGS",
    "ROW_FLOATS",
    "START_KEY",
    "Phase",
    "journal_path",
    "journal_schema",
]

JOURNAL_FORMAT = "dynid.journal/1"
#: The header's word on what ``cycle`` counts: :data:`CYCLE_SYNC_SLOT`, the slot of the
#: nominal SYNC grid (a skipped slot leaves a gap); journals without it counted the
#: SYNCs sent, and their skipped slots are read off the master's clock.
CYCLE_KEY = "cycle"
CYCLE_SYNC_SLOT = "sync_grid_slot"
HEADER_KEY = b"dynid.journal"
#: custom metadata key of the end marker batch (see the module docstring)
END_KEY = "dynid.journal.end"
#: custom metadata key of the start marker: what the recorder learnt after the header was
#: written (the drives' time source, the planned cycles), before the first SYNC
START_KEY = "dynid.journal.start"
JOURNAL_SUFFIX = ".journal.arrows"

FLOAT_FIELDS = ("q_cmd", "q", "cur", "tau")
#: per-row extras after the joint columns: float (NaN when a sample lacks it), bool flags
ROW_FLOATS = ("t_latch", "t_bus")
ROW_FLAGS = ("stale", "clipped")
#: per joint, only in a recording with feed-forward: float N·m, bool
FF_FIELDS = ("tau_ff", "ff_clipped")


def has_feedforward(header: dict[str, Any]) -> bool:
    """Whether a journal with this header carries the feed-forward columns."""
    session = header.get("session")
    return isinstance(session, dict) and session.get("feedforward") is not None


class Phase(IntEnum):
    """Which part of the setpoint stream a cycle belongs to."""

    APPROACH = 0
    TRAJECTORY = 1
    REST = 2




def journal_path(out: str | os.PathLike[str]) -> Path:
    """``session.parquet`` -> ``session.parquet.journal.arrows`` (same folder)."""
    out = Path(out)
    return out.with_name(out.name + JOURNAL_SUFFIX)


def journal_schema(n_joints: int, header: dict[str, Any]) -> pa.Schema:
    """Schema of a journal of ``n_joints`` joints, carrying ``header`` as JSON."""
    fields: list[pa.Field] = [
        pa.field("cycle", pa.int64(), nullable=False),
        pa.field("t_master", pa.float64()),
        pa.field("phase", pa.int8(), nullable=False),
        pa.field("valid", pa.bool_(), nullable=False),
    ]
    for i in range(1, n_joints + 1):
        fields += [pa.field(f"{name}{i}", pa.float64()) for name in FLOAT_FIELDS]
        fields.append(pa.field(f"enc{i}", pa.int64()))
        fields.append(pa.field(f"status{i}", pa.uint16()))
    fields += [pa.field(name, pa.float64()) for name in ROW_FLOATS]
    fields += [pa.field(name, pa.bool_(), nullable=False) for name in ROW_FLAGS]
    if has_feedforward(header):
        fields += [pa.field(f"tau_ff{i}", pa.float64()) for i in range(1, n_joints + 1)]
        fields += [pa.field(f"ff_clipped{i}", pa.bool_(), nullable=False)
                   for i in range(1, n_joints + 1)]
    head = dict(header)
    head.setdefault("format", JOURNAL_FORMAT)
    head["n_joints"] = n_joints
    return pa.schema(fields, metadata={HEADER_KEY: json.dumps(head).encode()})

