"""The fleet's parts on their own: keys, settings hash, the store, the detector, imports."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ident.fleet.detect import DetectorSettings, change_point, detect, inflation
from ident.fleet.errors import FleetBusy, FleetInputError
from ident.fleet.keys import expand, result_key, split_key
from ident.fleet.settings import FleetSettings
from ident.fleet.store import FleetStore
from ident.fleet.trends import terms_of


def test_expand_files_folders_and_patterns(tmp_path: Path) -> None:
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "b").mkdir()
    for name in ("a/x.parquet", "a/b/y.parquet", "a/.hidden.parquet", "a/notes.txt",
                 "z.parquet"):
        (tmp_path / name).write_bytes(b"")
    got = expand([tmp_path / "a", str(tmp_path / "*.parquet"), tmp_path / "z.parquet"])
    assert [p.name for p in got] == ["y.parquet", "x.parquet", "z.parquet"]
    with pytest.raises(FleetInputError, match="no such session"):
        expand([tmp_path / "missing.parquet"])
    with pytest.raises(FleetInputError, match="matches no session"):
        expand([str(tmp_path / "*.csv")])


def test_keys_join_session_hash_and_settings_hash() -> None:
    key = result_key("ab" * 32, "cd" * 32)
    assert split_key(key) == ("ab" * 32, "cd" * 8)
    a, b = FleetSettings(), FleetSettings(friction="sign")
    assert a.digest() == FleetSettings().digest() and a.digest() != b.digest()
    assert FleetSettings(methods=("WLS",)).digest() == a.digest()  # method names normalised
    with pytest.raises(Exception, match="unknown method"):
        FleetSettings(methods=("nope",)).digest()


def test_exclusive_atomic_write_never_replaces(tmp_path: Path) -> None:
    from ident.kit.atomic import write_text_atomic

    p = tmp_path / "r.json"
    write_text_atomic(p, "first", exclusive=True)
    with pytest.raises(FileExistsError):
        write_text_atomic(p, "second", exclusive=True)
    assert p.read_text() == "first" and [f.name for f in tmp_path.iterdir()] == ["r.json"]


def test_one_run_per_fleet_folder_and_leftovers_swept(tmp_path: Path) -> None:
    with FleetStore(tmp_path / "F") as store:
        (store.results / ".x.json.abc.tmp").write_text("half")
        with pytest.raises(FleetBusy), FleetStore(tmp_path / "F"):
            pass
    with FleetStore(tmp_path / "F") as store:
        assert not list(store.results.iterdir())  # swept on open
    (tmp_path / "file").write_text("")
    with pytest.raises(FleetInputError, match="existing file"), FleetStore(tmp_path / "file"):
        pass


def test_detector_finds_a_step_and_a_ramp_where_they_start() -> None:
    rng = np.random.default_rng(1)
    m, p = 30, 40
    s = np.full((m, p), 0.01)
    x = 1.0 + 0.03 * rng.standard_normal((m, p))  # scatter 3x the stated std
    x[17:, 3] += 0.5  # a jump at session 17
    x[20:, 7] += 0.03 * np.arange(1, m - 19)  # a drift from session 20 (1 σ a session)
    alarms, ev = detect(x, s, DetectorSettings())
    assert 2.0 < np.sqrt(ev["lam2"]) < 4.5
    found = {a.term: a for a in alarms}
    assert set(found) == {3, 7}
    assert found[3].onset == 17 and found[3].shape == "step" and found[3].rule == "shewhart"
    assert abs(found[7].onset - 20) <= 2 and found[7].direction == 1


def test_detector_is_quiet_on_noise_many_terms_many_sessions() -> None:
    false = 0
    for seed in range(10):
        rng = np.random.default_rng(100 + seed)
        s = np.exp(rng.normal(-4, 0.3, (40, 50)))  # sessions of varying quality
        x = 2.0 + 2.5 * s * rng.standard_normal((40, 50))
        alarms, _ = detect(x, s, DetectorSettings())
        false += len(alarms)
    assert false <= 1  # 10 x 50 terms x 35 sessions


def test_inflation_is_one_when_the_stds_are_right() -> None:
    rng = np.random.default_rng(3)
    s = np.full((6, 200), 0.1)
    x = 0.1 * rng.standard_normal((6, 200))
    assert inflation(x, s, 6) == pytest.approx(1.0, abs=0.25)
    assert change_point(np.r_[np.zeros(5), np.full(3, 9.0)], 0, 7) == (5, "step")


def test_terms_name_their_joints_owner_first() -> None:
    joints = [f"joint{i}" for i in range(1, 7)]
    t = terms_of(["joint2.fc", "joint5.mz - 0.1*joint6.m + joint6.mz", "joint1.Izz + joint1.Im"],
                 joints)
    assert (t[0].kind, t[0].joints) == ("friction", ("joint2",))
    assert (t[1].kind, t[1].joints, t[1].owner) == ("inertia", ("joint5", "joint6"), "joint5")
    assert t[2].has("joint1", "Im") and not t[2].has("joint2", "Im")


def test_import_ident_and_its_cli_stay_light() -> None:
    code = ("import sys, ident, ident.cli, ident.fleet, ident.fleet.cli, ident.fleet.run; "
            "ident.cli._parser(); "
            "print(sorted(m for m in ('dask', 'distributed', 'pandas', 'pinocchio') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "[]"
