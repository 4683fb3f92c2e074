"""ident.kit.atomic: the one atomic-write helper (crash mid-write, modes, folder fsync)."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from ident.kit import atomic
from ident.kit.atomic import FILE_MODE, write_atomic, write_bytes_atomic, write_text_atomic


class Boom(Exception):
    pass


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


def test_crash_in_callback_keeps_old_file_and_leaves_no_temp(tmp_path: Path) -> None:
    dest = tmp_path / "session.parquet"
    dest.write_bytes(b"old content")

    def half_write(tmp: Path) -> None:
        tmp.write_bytes(b"half of the new")
        raise Boom("writer died")

    with pytest.raises(Boom):
        write_atomic(dest, half_write)
    assert dest.read_bytes() == b"old content"
    assert _leftovers(tmp_path) == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["session.parquet"]


def test_keyboard_interrupt_mid_write_leaves_no_file(tmp_path: Path) -> None:
    dest = tmp_path / "result.json"

    def interrupted(tmp: Path) -> None:
        tmp.write_text("{")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_atomic(dest, interrupted)
    assert list(tmp_path.iterdir()) == []


def test_failing_rename_removes_temp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    dest = tmp_path / "out.txt"
    dest.write_text("old")

    def no_replace(src: str, dst: str) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(atomic.os, "replace", no_replace)
    with pytest.raises(OSError, match="No space"):
        write_text_atomic(dest, "new")
    assert dest.read_text() == "old"
    assert _leftovers(tmp_path) == []


@pytest.mark.parametrize("mode", [FILE_MODE, 0o600, 0o640])
def test_mode_whatever_the_umask(tmp_path: Path, mode: int) -> None:
    old = os.umask(0o077)
    try:
        p = write_text_atomic(tmp_path / "r.md", "# report\n", mode=mode)
    finally:
        os.umask(old)
    assert stat.S_IMODE(p.stat().st_mode) == mode


def test_default_mode_is_0644(tmp_path: Path) -> None:
    assert FILE_MODE == 0o644
    p = write_bytes_atomic(tmp_path / "b.bin", b"\x00\x01")
    assert stat.S_IMODE(p.stat().st_mode) == 0o644
    assert p.read_bytes() == b"\x00\x01"


def test_text_replaces_and_encodes(tmp_path: Path) -> None:
    p = tmp_path / "t.txt"
    p.write_text("old")
    write_text_atomic(p, "N·m\n")
    assert p.read_bytes() == "N·m\n".encode()


def test_file_and_folder_fsynced_before_and_after_rename(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    events: list[tuple[str, str]] = []
    real_fsync, real_replace = os.fsync, os.replace

    def rec_fsync(fd: int) -> None:
        target = os.readlink(f"/proc/self/fd/{fd}")
        events.append(("fsync", target))
        real_fsync(fd)

    def rec_replace(src: str, dst: str) -> None:
        events.append(("replace", str(dst)))
        real_replace(src, dst)

    monkeypatch.setattr(atomic.os, "fsync", rec_fsync)
    monkeypatch.setattr(atomic.os, "replace", rec_replace)
    dest = tmp_path / "x.json"
    write_text_atomic(dest, "{}\n")
    kinds = [k for k, _ in events]
    assert kinds == ["fsync", "replace", "fsync"]
    assert Path(events[0][1]).parent == tmp_path and events[0][1].endswith(".tmp")
    assert events[1][1] == str(dest)
    assert events[2][1] == str(tmp_path)  # the folder, after the rename


def test_folder_fsync_failure_is_tolerated(tmp_path: Path, monkeypatch: pytest.MonkeyPatch
                                           ) -> None:
    calls: list[int] = []
    real_fsync = os.fsync

    def fsync(fd: int) -> None:
        calls.append(fd)
        if os.path.isdir(os.readlink(f"/proc/self/fd/{fd}")):
            raise OSError(22, "Invalid argument")  # a file system that cannot fsync a folder
        real_fsync(fd)

    monkeypatch.setattr(atomic.os, "fsync", fsync)
    p = write_text_atomic(tmp_path / "y.txt", "ok")
    assert p.read_text() == "ok" and len(calls) == 2


def test_missing_folder_raises_and_writes_nothing(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        write_text_atomic(tmp_path / "absent" / "z.txt", "x")
    assert list(tmp_path.iterdir()) == []


def test_no_other_atomic_write_in_the_product() -> None:
    """Every rename-into-place of the product is this helper's (no hand-rolled twin)."""
    root = Path(__file__).resolve().parents[2]
    offenders = []
    for pkg in ("ident", "daq", "drivers"):
        for f in sorted((root / pkg).rglob("*.py")):
            if f == root / "ident" / "kit" / "atomic.py":
                continue
            text = f.read_text(encoding="utf-8")
            for needle in ("os.replace(", "mkstemp(", "NamedTemporaryFile("):
                if needle in text:
                    offenders.append(f"{f.relative_to(root)}: {needle}")
    # ident.kit.paths probes a folder's writability with mkstemp (no file is written there)
    assert offenders == ["ident/kit/paths.py: mkstemp("]


def test_figures_are_written_atomically_in_their_suffix_format(tmp_path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    from ident.report.plots import save_figure

    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    png = save_figure(fig, tmp_path / "v.png", dpi=30)
    svg = save_figure(fig, tmp_path / "v.svg", dpi=30)
    plt.close(fig)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert b"<svg" in svg.read_bytes()[:400]
    assert stat.S_IMODE(png.stat().st_mode) == FILE_MODE and _leftovers(tmp_path) == []

    class Dying:
        def savefig(self, tmp: Path, **_kw: object) -> None:
            Path(tmp).write_bytes(b"\x89PNG half")
            raise Boom("renderer died")

    with pytest.raises(Boom):
        save_figure(Dying(), png, dpi=30)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and _leftovers(tmp_path) == []
