"""`daq bus scan` and `daq bus commission --dry-run` from the command line."""

from __future__ import annotations

from pathlib import Path

import pytest

from daq.cli import main

pytest.importorskip("drivers.sim.cell")


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))


def test_scan_sim_lists_six_nodes_with_identity(cell_dir: Path, capsys) -> None:
    code = main(["bus", "scan", "--sim", "--config", str(cell_dir / "cell.toml")])
    out = capsys.readouterr().out.splitlines()
    assert code == 0, out
    assert "6 nodes answered" in out[0] and "1000000 bit/s" in out[0]
    rows = [line.split() for line in out[2:]]
    assert [r[0] for r in rows] == ["1", "2", "3", "4", "5", "6"]
    assert all(r[-1] == "ok" and "0x00000D1D" in r and "0x00150100" in r for r in rows)


def test_scan_flags_the_node_whose_identity_differs(cell_dir: Path, capsys) -> None:
    cfg = cell_dir / "cell.toml"
    _edit(cfg, "node_id = 3\n", "node_id = 3\nproduct_code = 0x999\n")
    code = main(["bus", "scan", "--sim", "--config", str(cfg)])
    out = capsys.readouterr().out.splitlines()
    assert code == 1
    flagged = [line for line in out[2:] if not line.rstrip().endswith(" ok")]
    assert len(flagged) == 1 and flagged[0].split()[0] == "3"
    assert "product code 0x00150100, the configuration expects 0x00000999" in flagged[0]


def test_commission_dry_run_lists_the_plan(cell_dir: Path, capsys) -> None:
    eds = (cell_dir / "gsk_150sjtrg.eds").read_text()
    (cell_dir / "j2.dcf").write_text(eds.replace("[6072]\n", "[6072]\nParameterValue=2500\n"))
    cfg = cell_dir / "cell.toml"
    _edit(cfg, "node_id = 2\n", 'node_id = 2\ndcf = "j2.dcf"\n')
    assert main(["bus", "commission", "--dry-run", "--config", str(cfg)]) == 0
    out = capsys.readouterr().out
    assert "drive 2: 1 values from" in out and "write 0x6072:0" in out and "(2500)" in out
    assert "drive 1: no DCF configured" in out
    assert "drive 2 (joint2): identity checked: vendor id 0x00000D1D (its EDS)" in out
    assert main(["bus", "commission", "--config", str(cfg)]) == 2  # listing only


def test_lss_inquire_and_set_from_the_command_line(cell_dir: Path, capsys) -> None:
    import tomllib

    from drivers.sim.cell import SimCell
    from drivers.spec import BusSpec
    from tests.drivers.conftest import joint
    from tests.drivers.vendor_dicts import epos4_like, export

    channel = tomllib.loads((cell_dir / "cell.toml").read_text())["bus"]["channel"]
    eds = export(epos4_like(4), cell_dir / "epos4.eds")
    cfg = str(cell_dir / "cell.toml")
    with SimCell(BusSpec("virtual", channel), [joint(4, eds=eds)], eds) as sim:
        assert main(["bus", "lss", "--config", cfg]) == 0
        assert "vendor 0x000000FB" in capsys.readouterr().out
        assert main(["bus", "lss", "--config", cfg, "--node-id", "12", "--vendor", "0xFB",
                     "--product", "0x65000000", "--revision", "0x01000000",
                     "--serial", "4"]) == 0
        assert "node id 12 stored" in capsys.readouterr().out
        assert sim.drives[0].lss is not None and sim.drives[0].lss.stored_node_id == 12
        assert main(["bus", "lss", "--config", cfg, "--node-id", "12"]) == 2
        assert "full identity" in capsys.readouterr().err
