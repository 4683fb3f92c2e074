"""Torque feed-forward (daq.feedforward): the offsets, the refusals, the frames on the bus."""

from __future__ import annotations

import copy
import json
import threading
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from daq.cli import main
from daq.config import load_config
from daq.errors import InputError
from daq.feedforward import FeedforwardSettings, permille_scale, plan_feedforward
from daq.recorder import Recording, RecordRequest, prepare

from .helpers import session_meta
from .rpdo_frames import enable_lines, read_log, rpdo_stream

pytest.importorskip("drivers.sim.cell")

RATE = 200.0
GOLDEN = Path(__file__).resolve().parents[1] / "data" / "rpdo_golden.json"


#: how a run on an overloaded machine ends that says nothing of feed-forward: a late master,
#: a simulated drive's late TPDO or heartbeat (and its EMCY for the master's heartbeat)
LOAD_STOPS = ("master_stalled", "drive_error", "heartbeat_lost", "emergency")


@pytest.fixture()
def patient(monkeypatch: pytest.MonkeyPatch) -> None:
    """A loaded 2-core machine delays the simulated drives' TPDOs now and then: the cell
    waits longer before it calls a drive lost (the frames sent do not depend on it)."""
    from drivers.cycle.loop import SyncLoop

    monkeypatch.setattr(SyncLoop, "MAX_MISSING_CYCLES", 60)


@pytest.fixture(scope="module")
def nominal() -> dict[str, Any]:
    """The RH06's nominal result (its URDF's inertials), with some rotor inertia and
    friction so every term of the model shows in the offsets."""
    from ident.model.nominal import nominal_result
    from ident.model.robot import load_robot

    robot = load_robot()
    return nominal_result(robot, im=[0.05] * 6, fc=[1.0] * 6, fv=[0.5] * 6)


def _write(tmp: Path, result: dict[str, Any], name: str = "result.json") -> Path:
    from ident.result import write_result

    return write_result(tmp / name, result)


def _config(cell_dir: Path, **overrides: Any) -> Any:
    return load_config(cell_dir / "cell.toml", env={},
                       overrides={"cell.rate_hz": RATE, **overrides})


def _request(cell_dir: Path, out: Path, ff: FeedforwardSettings | None, **kw: Any
             ) -> RecordRequest:
    return RecordRequest(config=kw.pop("config", None) or _config(cell_dir), traj="short",
                         out=out, sim=True, rest_s=0.3, feedforward=ff, **kw)


# ------------------------------------------------------------------ the offsets themselves


def test_offsets_are_the_model_at_the_commanded_state_in_permille_and_clipped(
        cell_dir: Path, tmp_path: Path, nominal: dict[str, Any]) -> None:
    import ident

    path = _write(tmp_path, nominal)
    model = ident.load_model(path)
    cfg = _config(cell_dir)
    rng = np.random.default_rng(3)
    q = np.array([0.0, -1.2, -0.6, 0.0, 0.3, 0.0]) + 0.2 * rng.standard_normal((50, 6))
    dq, ddq = rng.standard_normal((50, 6)), 3 * rng.standard_normal((50, 6))
    joints = list(cfg.joints)
    assert joints[1].direction == -1  # the sign of the chain is part of what is checked
    limit = np.array([1.0, 0.4, 1.0, 1.0, 1.0, 0.01])
    plan = plan_feedforward(model, q, dq, ddq, joints, limit)
    tau = model.tau(q, dq, ddq)
    np.testing.assert_allclose(plan.tau_model, tau)
    # 0x60B2 is thousandths of the MOTOR rated torque; joint torque = dir*N*eta*T_motor
    per_unit = np.array([j.direction * j.gear_ratio * j.efficiency * j.rated_torque_nm / 1000
                         for j in joints])
    np.testing.assert_allclose(permille_scale(joints), per_unit)
    want = np.rint(tau / per_unit)
    lim = np.floor(1000 * limit + 1e-9)
    np.testing.assert_array_equal(plan.raw, np.clip(want, -lim, lim))
    np.testing.assert_array_equal(plan.clipped, np.abs(want) > lim)
    assert plan.clipped[:, 5].any() and not plan.clipped[:, 0].all()
    assert np.abs(plan.raw[:, 1]).max() <= 400 and np.abs(plan.raw[:, 5]).max() <= 10
    # what is recorded as tau_ff is the joint torque the sent value stands for
    np.testing.assert_allclose(plan.tau_ff, plan.raw * per_unit)
    unclipped = ~plan.clipped
    np.testing.assert_allclose(plan.tau_ff[unclipped], tau[unclipped],
                               atol=0.51 * np.abs(per_unit).max())
    assert plan.summary()["clipped_cycles"] == [int(v) for v in plan.clipped.sum(axis=0)]


# ------------------------------------------------------------------ refusals before the bus


def _mutated(nominal: dict[str, Any], how: str) -> dict[str, Any]:
    res = copy.deepcopy(nominal)
    if how == "hash":
        res["robot"]["urdf_sha256"] = "f" * 64
    elif how == "names":
        res["robot"]["joints"][0] = "shoulder"
        for e in res["methods"]["nominal"]["parameters"]:
            if e["joint"] == "joint1":
                e["joint"] = "shoulder"
    elif how == "count":
        res["robot"]["joints"] = res["robot"]["joints"][:5]
        m = res["methods"]["nominal"]
        m["parameters"] = [e for e in m["parameters"] if e["joint"] != "joint6"]
        m["train_rms"] = m["train_rms"][:5]
    elif how == "inconsistent":
        m = res["methods"]["nominal"]
        m["physically_consistent"] = False
        m["inconsistent"] = [{"joint": "joint3", "what": "pseudo-inertia not PSD"}]
        for e in m["parameters"]:
            if e["joint"] == "joint3" and e["name"] == "m":
                e["value"] = -4.0
    return res


@pytest.mark.parametrize("how, words", [
    ("hash", "SHA-256"), ("names", "joints"), ("count", "5 joints"),
    ("inconsistent", "not physically consistent")])
def test_a_result_for_another_robot_is_refused_in_planning(
        cell_dir: Path, tmp_path: Path, nominal: dict[str, Any], how: str, words: str) -> None:
    path = _write(tmp_path, _mutated(nominal, how))
    req = _request(cell_dir, tmp_path / "s.parquet", FeedforwardSettings(result=path))
    with pytest.raises(InputError, match=words):
        prepare(req)


def test_an_inconsistent_model_passes_only_when_allowed(
        cell_dir: Path, tmp_path: Path, nominal: dict[str, Any]) -> None:
    path = _write(tmp_path, _mutated(nominal, "inconsistent"))
    ff = FeedforwardSettings(result=path, allow_inconsistent=True)
    plan = prepare(_request(cell_dir, tmp_path / "s.parquet", ff))
    assert plan.feedforward.source["physically_consistent"] is False


def test_a_drive_without_a_mappable_torque_offset_is_refused(
        cell_dir: Path, tmp_path: Path, nominal: dict[str, Any]) -> None:
    eds = cell_dir / "gsk_150sjtrg.eds"
    text = eds.read_text()
    head, _, tail = text.partition("[60B2]")
    body, sep, rest = tail.partition("\n[")
    eds.write_text(head + "[60B2]" + body.replace("PDOMapping=1", "PDOMapping=0") + sep + rest)
    path = _write(tmp_path, nominal)
    req = _request(cell_dir, tmp_path / "s.parquet", FeedforwardSettings(result=path))
    with pytest.raises(InputError, match="0x60B2"):
        prepare(req)


def test_a_rate_the_wider_rpdo_does_not_fit_is_refused(
        cell_dir: Path, tmp_path: Path, nominal: dict[str, Any]) -> None:
    # 6 drives at 500 kbit/s: the 6-byte RPDO layout carries 296 Hz, the 8-byte one 276
    cfg = _config(cell_dir, **{"bus.interface": "socketcan", "bus.channel": "vcan9",
                               "bus.bitrate": 500_000, "cell.rate_hz": 290.0})
    path = _write(tmp_path, nominal)
    without = RecordRequest(config=cfg, traj="short", out=tmp_path / "a.parquet")
    prepare(without)  # fits without feed-forward
    req = RecordRequest(config=cfg, traj="short", out=tmp_path / "b.parquet",
                        feedforward=FeedforwardSettings(result=path))
    with pytest.raises(InputError, match=r"8 bytes.*276 Hz"):
        prepare(req)


def test_the_config_table_turns_it_on(cell_dir: Path, tmp_path: Path,
                                      nominal: dict[str, Any]) -> None:
    _write(cell_dir, nominal, "model.json")
    toml = cell_dir / "cell.toml"
    toml.write_text(toml.read_text().replace(
        "[supervision]", '[feedforward]\nresult = "model.json"\nlimit = 0.8\n\n[supervision]'))
    cfg = _config(cell_dir)
    assert cfg.feedforward.enabled and cfg.feedforward.result == cell_dir / "model.json"
    np.testing.assert_allclose(cfg.feedforward.limits(6), 0.8)
    toml.write_text(toml.read_text().replace("limit = 0.8", "limit = [0.5, 0.5]"))
    with pytest.raises(InputError, match=r"feedforward\.limit"):
        _config(cell_dir)


# ------------------------------------------------------------------ on the bus


class _Listener:
    """Every frame on a virtual channel while it is open."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.frames: list[can.Message] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(0.05)
            if msg is not None:
                self.frames.append(msg)

    def close(self) -> list[can.Message]:
        self._stop.set()
        self._thread.join()
        self.bus.shutdown()
        return self.frames


def test_a_mismatched_result_sends_nothing_on_the_bus(
        cell_dir: Path, tmp_path: Path, nominal: dict[str, Any], capsys: Any) -> None:
    """A real cell (simulated drives on the config's channel, not --sim): the refusal comes
    before the master's first frame (NMT, SDO, RPDO, SYNC), which a listener would hear."""
    from daq.sim_serve import make_sim_cell

    cfg = _config(cell_dir)
    path = _write(tmp_path, _mutated(nominal, "hash"))
    with make_sim_cell(cfg, cfg.bus):
        listener = _Listener(cfg.bus.channel)
        try:
            code = main(["record", "--traj", "short", "--config", str(cell_dir / "cell.toml"),
                         "--rate", str(RATE), "--out", str(tmp_path / "s.parquet"),
                         "--no-progress", "--feedforward", str(path)])
        finally:
            frames = listener.close()
    err = capsys.readouterr().err
    assert code == 2, err
    assert "SHA-256" in err and err.count("\n") == 1  # one sentence
    master = [f for f in frames
              if f.arbitration_id == 0 or f.arbitration_id == 0x80
              or 0x200 <= f.arbitration_id < 0x280 or 0x600 <= f.arbitration_id < 0x680]
    assert master == []
    assert not (tmp_path / "s.parquet").exists()


def test_ff_off_puts_the_frames_of_before_on_the_bus(cell_dir: Path, tmp_path: Path,
                                                     capsys: Any, patient: None) -> None:
    """The RPDO stream of a short recording without feed-forward, bit for bit that of the
    code before feed-forward (the golden was recorded on commit 3a25d9c by
    ``tests/daq/rpdo_frames.py`` from a candump of exactly this command). Every RPDO of the
    stream is compared, in order; the quick-stop ones at the end only by length and
    controlword (their count follows the drives' stop ramps, i.e. timing)."""
    import gzip

    dump = tmp_path / "bus.log"
    code = main(["record", "--traj", "short", "--config", str(cell_dir / "cell.toml"), "--sim",
                 "--rate", str(RATE), "--rest", "0.3", "--out", str(tmp_path / "s.parquet"),
                 "--no-progress", "--candump", str(dump)])
    err = capsys.readouterr().err
    frames = read_log(dump)
    lines = enable_lines(frames)
    golden_lines = gzip.decompress(GOLDEN.with_suffix(".txt.gz").read_bytes()).decode().split()
    assert len(lines) > 120, err  # a run cut short by a loaded machine still compares
    assert lines == golden_lines[: len(lines)]
    if code == 0:  # completed: the whole stream, hash and all
        assert rpdo_stream(frames) == json.loads(GOLDEN.read_text())
    else:  # what a loaded machine does to the simulated cell: late TPDOs, a late master
        assert "sent no TPDO" in err or "master_stalled" in err, err
    meta = session_meta(tmp_path / "s.parquet")
    assert "feedforward" not in meta


def _add_velocity_offset(eds: Path) -> None:
    """Give the cell's EDS a PDO-mappable 0x60B1 velocity offset (INTEGER32)."""
    entry = ("[60B1]\nParameterName=Velocity offset\nObjectType=0x7\nDataType=0x0004\n"
             "AccessType=rww\nDefaultValue=0\nPDOMapping=1\n\n")
    eds.write_text(eds.read_text().replace("[60B2]\n", entry + "[60B2]\n", 1))


def test_the_velocity_offset_is_mapped_only_where_the_drive_has_it(cell_dir: Path) -> None:
    import canopen

    from drivers.drive.pdo import choose_layout

    eds = cell_dir / "gsk_150sjtrg.eds"
    plain = choose_layout(canopen.import_od(str(eds)), 1, torque_offset=True,
                          velocity_offset=True)
    assert plain.velocity_offset is None  # the fixture's drive has no 0x60B1: not asked for
    assert plain.encode_rpdo(-1, 0x0F, -300) == bytes.fromhex("ffffffff0f00d4fe")
    _add_velocity_offset(eds)
    od = canopen.import_od(str(eds))
    both = choose_layout(od, 3, torque_offset=True, velocity_offset=True)
    assert both.velocity_offset is not None and both.rpdo2_cob_id == 0x303
    assert both.encode_rpdo2(-70000) == (-70000).to_bytes(4, "little", signed=True)
    off = choose_layout(od, 3)
    assert off.velocity_offset is None and off.torque_offset is None
    assert off.encode_rpdo(-1, 0x0F, 123) == bytes.fromhex("ffffffff0f00")  # 6 bytes, as before


@pytest.mark.parametrize("velocity", [False, True], ids=["torque", "torque+velocity"])
def test_ff_on_sends_the_planned_offsets_and_records_them(
        cell_dir: Path, tmp_path: Path, nominal: dict[str, Any], patient: None,
        velocity: bool) -> None:
    import pandas as pd

    from daq.feedforward import velocity_raw

    if velocity:
        _add_velocity_offset(cell_dir / "gsk_150sjtrg.eds")
    path = _write(tmp_path, nominal)
    out = tmp_path / "s.parquet"
    dump = tmp_path / "bus.log"
    ff = FeedforwardSettings(result=path, limit=(0.3,))  # some cycles clip at 0.3 rated
    for _ in range(3):  # what a loaded 2-core machine does to a simulated cell is retried
        dump.unlink(missing_ok=True)
        rec = Recording(prepare(_request(cell_dir, out, ff, candump=dump, force=True)))
        res = rec.run()
        if res.stop_reason not in LOAD_STOPS:
            break
    assert res.stop_reason == "completed", res.stop_detail
    plan = rec.ff_plan
    assert plan is not None and plan.clipped.any()
    import ident

    assert rec.stream is not None  # the model at the COMMANDED state of the whole stream
    np.testing.assert_allclose(plan.tau_model, ident.load_model(path).tau(*rec.stream))
    frames = [(i, d) for i, d in read_log(dump) if 0x201 <= i <= 0x206]
    assert {len(d) for _, d in frames} == {8}  # target, controlword, 0x60B2
    stream = [(i, d) for i, d in frames if d[4] == 0x0F]
    for j in range(6):
        sent = [int.from_bytes(d[6:8], "little", signed=True)
                for i, d in stream if i == 0x201 + j]
        assert sent == plan.raw[:, j].tolist()
    rpdo2 = [(i, d) for i, d in read_log(dump) if 0x301 <= i <= 0x306]
    if not velocity:
        assert rpdo2 == []
    else:  # RPDO2 after each RPDO1: the commanded velocity while moving, 0 in the stop
        cfg = _config(cell_dir)
        assert rec.stream is not None
        want = velocity_raw(rec.stream[1], list(cfg.joints), [True] * 6)
        for j in range(6):
            sent = [int.from_bytes(d, "little", signed=True) for i, d in rpdo2
                    if i == 0x301 + j]
            assert sent[: len(want)] == want[:, j].tolist()
            assert set(sent[len(want):]) <= {0}
        assert np.abs(want).max() > 1000
    frame = pd.read_parquet(out)
    meta = session_meta(out)
    ffm = meta["feedforward"]
    assert ffm["velocity_offset"]["joints"] == (list(_config(cell_dir).joint_names)
                                                if velocity else [])
    assert ffm["method"] == "nominal" and ffm["object"] == "0x60B2"
    assert ffm["urdf_sha256"] == nominal["robot"]["urdf_sha256"]
    assert ffm["limit_permille"] == [300] * 6
    assert ffm["clipped_cycles"] == [int(v) for v in plan.clipped.sum(axis=0)]
    # each row's setpoint, found by its commanded position in the planned stream (rows are
    # SYNC slots: a slot the loaded machine skipped leaves a gap in cycle, not a setpoint)
    assert rec.stream is not None
    q_plan = rec.stream[0]
    q_rows = frame[[f"q_cmd{j + 1}" for j in range(6)]].to_numpy()
    k = np.empty(len(frame), dtype=int)
    p = 0
    for r, q in enumerate(q_rows):
        while not np.allclose(q_plan[p], q, rtol=0.0, atol=1e-12):
            p += 1
        k[r] = p
    for j in range(6):
        np.testing.assert_allclose(frame[f"tau_ff{j + 1}"], plan.tau_ff[k, j])
        np.testing.assert_array_equal(frame[f"ff_clipped{j + 1}"], plan.clipped[k, j])


def test_a_cut_journal_keeps_the_feedforward_columns(tmp_path: Path) -> None:
    """``daq recover`` of a recording with feed-forward: the columns and the metadata
    survive a crash (they are journaled with each row, not added at the end)."""
    import dataclasses

    import pandas as pd

    from daq.journal import JournalWriter, Phase
    from daq.session_writer import session_from_journal

    from .helpers import fake_samples

    @dataclasses.dataclass
    class WithFF:
        base: Any
        tau_ff: np.ndarray
        ff_clipped: np.ndarray

        def __getattr__(self, name: str) -> Any:
            return getattr(self.base, name)

    j = tmp_path / "c.parquet.journal.arrows"
    ff_meta = {"method": "wls", "object": "0x60B2"}
    header = {"session": {"source": "daq", "feedforward": ff_meta,
                          "joints": [{"name": f"joint{i}"} for i in range(1, 7)]}}
    samples = fake_samples(40)
    with JournalWriter(j, 6, RATE, header=header) as w:
        for k, s in enumerate(samples):
            w.append(WithFF(s, np.arange(6) + k * 0.5, np.arange(6) == k % 6),
                     Phase.TRAJECTORY)
    out = tmp_path / "c.parquet"
    assert session_from_journal(j, out, stop_reason=None) == 40  # as daq recover does
    frame = pd.read_parquet(out)
    for i in range(6):
        np.testing.assert_allclose(frame[f"tau_ff{i + 1}"], i + 0.5 * np.arange(40))
        np.testing.assert_array_equal(frame[f"ff_clipped{i + 1}"], np.arange(40) % 6 == i)
    assert session_meta(out)["feedforward"] == ff_meta
    # without feed-forward in the header: none of the columns
    j2 = tmp_path / "d.parquet.journal.arrows"
    header["session"].pop("feedforward")
    with JournalWriter(j2, 6, RATE, header=header) as w:
        for s in samples:
            w.append(s)
    session_from_journal(j2, tmp_path / "d.parquet", stop_reason=None)
    assert not [c for c in pd.read_parquet(tmp_path / "d.parquet").columns if "ff" in c]
