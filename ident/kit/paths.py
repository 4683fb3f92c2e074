"""Output paths checked against input paths before anything is opened.

Every command that writes a file names its outputs and its inputs here first:
:func:`check_outputs` resolves them all (symbolic links, ``..``, hard links by
device and inode) and refuses, with one sentence, an output that is an input, an
output that is an existing folder, two outputs that are one file, a symbolic-link
loop, and an output folder that does not take a new file (probed by creating and
removing a temporary file: permission bits say nothing to root, and a read-only
mount has none to read). Both ``ident`` and ``daq`` use it (``ident`` may not import
``daq``; this module needs nothing but the standard library).
"""

from __future__ import annotations

import errno
import os
import tempfile
from collections.abc import Iterable, Mapping
from pathlib import Path

from ident.errors import InputError

__all__ = ["PathRefused", "check_folder_writable", "check_outputs", "resolve", "same_file"]


class PathRefused(InputError):
    """An output path would destroy an input, is a folder, or cannot be written."""


def resolve(path: str | os.PathLike[str], what: str) -> Path:
    """``path`` with every symbolic link and ``..`` resolved (it need not exist).

    Raises :class:`PathRefused` for a symbolic-link loop (``what`` names the path's role).
    """
    p = Path(path)
    try:
        os.stat(p)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise PathRefused(f"{p}: the {what} is a loop of symbolic links.") from None
    except ValueError as exc:  # an embedded NUL byte
        raise PathRefused(f"{p!r}: the {what} is not a valid path ({exc}).") from None
    return Path(os.path.realpath(p))


def same_file(a: Path, b: Path) -> bool:
    """True when the resolved paths ``a`` and ``b`` name one file (also via a hard link)."""
    if a == b:
        return True
    try:
        sa, sb = os.stat(a), os.stat(b)
    except OSError:
        return False
    return (sa.st_dev, sa.st_ino) == (sb.st_dev, sb.st_ino)


def check_folder_writable(folder: str | os.PathLike[str], what: str = "output folder") -> None:
    """Refuse a folder that does not exist or does not take a new file."""
    f = Path(folder) if str(folder) else Path(".")
    if not f.is_dir():
        raise PathRefused(f"{f}: the {what} does not exist.")
    try:
        fd, tmp = tempfile.mkstemp(prefix=".dynid-probe-", dir=f)
    except OSError as exc:
        raise PathRefused(
            f"{f}: the {what} is not writable ({exc.strerror or exc})."
        ) from None
    os.close(fd)
    os.unlink(tmp)


_PathArg = str | os.PathLike[str] | None


def check_outputs(
    outputs: Mapping[str, _PathArg],
    inputs: Mapping[str, _PathArg] | Iterable[tuple[str, _PathArg]],
    *,
    writable: bool = True,
) -> dict[str, Path]:
    """Check every output against every input and against each other; returns the
    resolved outputs by role.

    ``outputs``/``inputs``: role (``"session"``, ``"trajectory"``, ...) -> path
    (``None`` entries are skipped). With ``writable`` the folder of every output
    must exist and take a new file. Raises :class:`PathRefused`.
    """
    items = inputs.items() if isinstance(inputs, Mapping) else inputs
    ins = [(role, Path(p), resolve(p, role)) for role, p in items if p is not None]
    outs = [(role, Path(p), resolve(p, role)) for role, p in outputs.items() if p is not None]
    for role, given, real in outs:
        if real.is_dir():
            raise PathRefused(f"{given}: the {role} is an existing folder; give a file name.")
        for irole, igiven, ireal in ins:
            if same_file(real, ireal):
                raise PathRefused(
                    f"{given}: the {role} would overwrite the {irole} {igiven}; "
                    "choose another output name."
                )
    for i, (role, given, real) in enumerate(outs):
        for orole, ogiven, oreal in outs[i + 1:]:
            if same_file(real, oreal):
                raise PathRefused(f"{given}: the {role} and the {orole} {ogiven} are one file.")
    if writable:
        for folder in dict.fromkeys(real.parent for _, _, real in outs):
            check_folder_writable(folder)
    return {role: real for role, _, real in outs}
