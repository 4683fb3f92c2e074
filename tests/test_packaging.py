"""Packaging: every package is listed in pyproject.toml and the data files are found
through the installed package ``dynid_fixtures``, not through the source tree."""

from __future__ import annotations

import tomllib
from pathlib import Path

import dynid_fixtures
from daq.config import DEFAULT_CONFIG
from daq.traj.io import DEFAULT_SEARCH_DIR
from ident.model.robot import DEFAULT_URDF

ROOT = Path(__file__).resolve().parents[1]


def test_every_package_is_listed() -> None:
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
                 ["packages"])  # fmt: skip
    found = {
        ".".join(init.parent.relative_to(ROOT).parts)
        for top in ("daq", "ident", "drivers")
        for init in (ROOT / top).rglob("__init__.py")
    }
    assert found <= listed, f"packages missing from pyproject.toml: {sorted(found - listed)}"
    assert "dynid_fixtures" in listed


def test_defaults_come_from_the_data_package() -> None:
    cell = dynid_fixtures.cell_dir()
    assert cell == Path(dynid_fixtures.__file__).parent / "rh06"
    assert cell / "rh06.urdf" == DEFAULT_URDF and DEFAULT_URDF.is_file()
    assert cell / "cell.toml" == DEFAULT_CONFIG and DEFAULT_CONFIG.is_file()
    assert cell == DEFAULT_SEARCH_DIR and (cell / "fourier5.traj.json").is_file()


def test_package_data_globs_cover_every_shipped_file() -> None:
    """A data file added to fixtures/ without a matching package-data glob would be
    missing from the wheel: fail here instead of on a user's machine."""
    from fnmatch import fnmatch

    globs = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"][
        "package-data"]["dynid_fixtures"]  # fmt: skip
    shipped = [p.relative_to(ROOT / "fixtures").as_posix()
               for p in (ROOT / "fixtures").rglob("*")
               if p.is_file() and p.suffix not in (".py", ".pyc")]  # fmt: skip
    missing = [f for f in shipped if not any(fnmatch(f, g) for g in globs)]
    assert not missing, f"fixtures not shipped in the wheel: {missing}"


def test_version_is_written_once(capsys) -> None:  # type: ignore[no-untyped-def]
    """``--version`` of both commands prints the distribution's one version."""
    from importlib.metadata import version

    import pytest

    import ident
    from daq.cli import main as daq_main
    from ident.cli import main as ident_main

    assert version("dynid") == ident.__version__
    for prog, main in (("daq", daq_main), ("ident", ident_main)):
        with pytest.raises(SystemExit) as stop:
            main(["--version"])
        assert stop.value.code == 0
        assert capsys.readouterr().out.strip() == f"{prog} (dynid) {ident.__version__}"
