"""Which files a ``daq`` command reads and writes, checked before anything is opened.

:func:`check_record_paths` names every input of ``daq record`` (trajectory, cell
config, URDF, EDS files) and every output (session, journal, simulator truth, candump
log) and hands them to :func:`ident.kit.paths.check_outputs`, which refuses an output that
is an input, an existing folder, a link loop, or lies in a folder that takes no new
file. :func:`check_recover_paths` does the same for ``daq recover`` (its output may
never be the journal it reads: the journal is deleted after the session is written).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from daq.errors import JournalError
from ident.kit.paths import check_outputs, resolve, same_file

__all__ = ["check_record_paths", "check_recover_paths", "record_inputs"]


def record_inputs(cfg: Any, traj_file: Path) -> list[tuple[str, Path]]:
    """``(role, path)`` of every file a recording reads."""
    inputs: list[tuple[str, Path]] = [
        ("trajectory", Path(traj_file)),
        ("cell configuration", Path(cfg.path)),
        ("URDF", Path(cfg.robot_urdf)),
        ("EDS file", Path(cfg.eds)),
    ]
    inputs += [(f"EDS file of {j.name}", Path(j.eds)) for j in cfg.joints if j.eds is not None]
    return inputs


def check_record_paths(
    cfg: Any, traj_file: Path, out: Path, journal: Path, truth: Path | None,
    candump: Path | None,
) -> None:
    """Refuse (:class:`ident.kit.paths.PathRefused`) outputs of ``daq record`` that would
    destroy an input or cannot be written, before the bus is opened."""
    check_outputs(
        {"session (--out)": out, "journal": journal, "truth file": truth,
         "candump log": candump},
        record_inputs(cfg, traj_file),
    )


def check_recover_paths(journal: Path, target: Path) -> None:
    """The recovered session may not be the journal (nor another name of it)."""
    real = resolve(journal, "journal")
    if same_file(resolve(target, "output"), real):
        raise JournalError(
            f"{target}: the output would overwrite the journal being recovered; "
            "choose another --out."
        )
    check_outputs({"recovered session": target}, [("journal", journal)])
