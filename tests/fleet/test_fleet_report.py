"""``ident fleet report``: the injected drifts found on the right robot, joint and day."""

from __future__ import annotations

import datetime as dt
import json
from pathlib import Path

import pytest

from ident.cli import main as ident_main


@pytest.fixture(scope="module")
def report(identified, tmp_path_factory: pytest.TempPathFactory):
    from ident.fleet.report import write_fleet_report

    out, _ = identified
    folder = tmp_path_factory.mktemp("report")
    path, data = write_fleet_report(out, folder)
    return path, data


def _day(sim: Path, day: int) -> str:
    from daq.sim_fleet import EPOCH

    del sim
    return (EPOCH + dt.timedelta(days=day)).strftime("%Y-%m-%d")


def test_injected_drifts_found_on_the_right_robot_joint_and_day(report, sim_sessions) -> None:
    _, data = report
    truth = json.loads((sim_sessions / "fleet_truth.json").read_text())
    robots = {r["robot_id"]: r for r in data["robots"]}
    for rec in truth["robots"]:
        got = robots[rec["serial"]]
        if not rec["events"]:
            assert got["alarms"] == [] and got["status"] == "steady", rec["serial"]
            continue
        (ev,) = rec["events"]
        assert got["alarms"], rec["serial"]
        if ev["kind"] == "friction_drift":
            assert got["suspects"] == [ev["joint"]]
            assert {a["term"] for a in got["alarms"]} <= {f"{ev['joint']}.fc",
                                                          f"{ev['joint']}.fv"}
            assert all(a["direction"] == 1 for a in got["alarms"])
        else:  # a payload: every alarmed term holds the last link's parameters
            assert got["suspects"] == ["joint6"]
            assert all("joint6" in a["joints"] for a in got["alarms"])
        assert got["onset"] == _day(sim_sessions, ev["day"]), rec["serial"]
        strongest = max(got["alarms"], key=lambda a: abs(a["z"]))
        assert strongest["onset"] == _day(sim_sessions, ev["day"])


def test_report_pages_and_figures(report) -> None:
    path, data = report
    text = path.read_text()
    assert "## Alarms" in text and "![summary](summary.png)" in text
    assert (path.parent / "summary.png").stat().st_size > 1000
    for r in data["robots"]:
        page = path.parent / "robots" / f"{r['robot_id']}.md"
        assert page.is_file() and (path.parent / "robots" / f"{r['robot_id']}.png").is_file()
        assert f"robots/{page.name}" in text
    assert (path.parent / "robots" / "RH06-0003_alarms.png").is_file()  # joint6.mx etc.
    assert "joint2.fc" in (path.parent / "robots" / "RH06-0002.md").read_text()


def test_report_cli_json_and_bad_folder(identified, tmp_path: Path, capsys) -> None:
    out, _ = identified
    assert ident_main(["fleet", "report", str(out), "--out", str(tmp_path / "r"), "--json",
                       "--no-plots"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert {r["robot_id"] for r in data["robots"]} == {f"RH06-{i:04d}" for i in range(1, 5)}
    assert not list((tmp_path / "r").rglob("*.png"))
    assert ident_main(["fleet", "report", str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a fleet folder" in err[0]
