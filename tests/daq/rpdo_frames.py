"""The RPDO stream of a short simulated recording, read back from its candump log.

Used by the feed-forward tests: with feed-forward off, the frames a recording puts on the
bus must be bit for bit those of the code before feed-forward existed
(``tests/data/rpdo_golden.json`` with its stream in ``rpdo_golden.txt.gz``, written by
:func:`main` on that code).
"""

from __future__ import annotations

import gzip
import hashlib
import json
import sys
from pathlib import Path

#: controlword of the trajectory stream's RPDOs (ENABLE OPERATION): the quick-stop frames
#: at the end are paced by the drives' own stop, so their count depends on timing
ENABLE_OPERATION = 0x0F


def read_log(path: Path) -> list[tuple[int, bytes]]:
    """``(can_id, data)`` of every frame in a python-can ``.log`` (canutils) file, in order."""
    out: list[tuple[int, bytes]] = []
    for line in Path(path).read_text().splitlines():
        parts = line.split()
        if len(parts) < 3 or "#" not in parts[2]:
            continue
        ident, _, data = parts[2].partition("#")
        out.append((int(ident, 16), bytes.fromhex(data)))
    return out


def enable_lines(frames: list[tuple[int, bytes]]) -> list[str]:
    """The ENABLE OPERATION RPDOs as ``ID:hex`` lines, in order."""
    return [f"{i:03X}:{d.hex()}" for i, d in frames
            if 0x201 <= i <= 0x27F and len(d) >= 6 and d[4] == ENABLE_OPERATION]


def rpdo_stream(frames: list[tuple[int, bytes]]) -> dict[str, object]:
    """The RPDOs (0x201..0x27F): the ENABLE OPERATION ones in order (count, SHA-256 of
    ``id:hex`` lines) and the set of lengths and controlwords of all of them."""
    rpdos = [(i, d) for i, d in frames if 0x201 <= i <= 0x27F]
    stream = [(i, d) for i, d in rpdos if len(d) >= 6 and d[4] == ENABLE_OPERATION]
    text = "\n".join(f"{i:03X}:{d.hex()}" for i, d in stream)
    return {
        "enable_frames": len(stream),
        "enable_sha256": hashlib.sha256(text.encode()).hexdigest(),
        "lengths": sorted({len(d) for _, d in rpdos}),
        "controlwords": sorted({int.from_bytes(d[4:6], "little") for _, d in rpdos}),
        "first": [f"{i:03X}:{d.hex()}" for i, d in stream[:6]],
    }


def main(argv: list[str]) -> int:
    """``python tests/daq/rpdo_frames.py bus.log golden.json``: write the golden (and its
    stream, ``golden.txt.gz`` beside it)."""
    log, out = Path(argv[0]), Path(argv[1])
    frames = read_log(log)
    out.write_text(json.dumps(rpdo_stream(frames), indent=1) + "\n")
    text = "\n".join(enable_lines(frames)) + "\n"
    out.with_suffix(".txt.gz").write_bytes(gzip.compress(text.encode(), mtime=0))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
