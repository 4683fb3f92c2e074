"""The plant behind real CANopen peers: 0x60B2 / 0x60B1 written by SDO or carried in the
master's RPDO mapping reach the cascade, and the reported current is what the current
loop delivered (not inverse dynamics)."""

from __future__ import annotations

import struct
import tomllib
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from drivers.sim.cell import SimCell
from drivers.sim.plant import Plant
from drivers.sim.truth import TrueParameters, build_model
from drivers.spec import ServoGains
from tests.sim.conftest import joint
from tests.sim.helpers import EDS, TRUE_PARAMS, URDF, enable

DT = 0.002
OPEN_LOOP = ServoGains(kp_per_s=1e-9, vel_bw_hz=1e-9, vel_ti_ms=1e9)


def _plant(names: list[str], servo: ServoGains, friction: bool = True) -> Plant:
    doc = tomllib.loads(TRUE_PARAMS.read_text())["joints"]
    model, _ = build_model(URDF, names)
    im, fc, fv = ([doc[n][k] if friction or k == "Im" else 0.0 for n in names]
                  for k in ("Im", "fc", "fv"))
    true = TrueParameters.from_model(model, names, im, fc, fv)
    return Plant(URDF, [joint(int(n[-1]), name=n, servo=servo) for n in names], true)


def _eds_with_velocity_offset(tmp: Path) -> Path:
    text = EDS.read_text()
    entry = ("[60B1]\nParameterName=Velocity offset\nObjectType=0x7\nDataType=0x0004\n"
             "AccessType=rww\nDefaultValue=0\nPDOMapping=1\n\n")
    text = text.replace("[60B2]\n", entry + "[60B2]\n", 1)
    out = tmp / "with_60b1.eds"
    out.write_text(text)
    return out


def _tpdo(master, node_id: int) -> tuple[int, int, int]:
    return struct.unpack("<ihH", master.log.of(0x180 + node_id)[-1][1])


def test_a_torque_offset_by_sdo_accelerates_the_joint_by_torque_over_inertia(bus, master):
    plant = _plant(["joint1"], OPEN_LOOP, friction=False)
    with SimCell(bus, [joint(1)], EDS, physics=plant, q0=np.zeros(1)) as cell:
        node = master.node(1)
        node.sdo[0x1006].raw = round(DT * 1e6)
        enable(node)
        node.nmt.state = "OPERATIONAL"
        master.sync(3, wait_ids=(0x181,))
        assert abs(cell.truth[-1].ddq[0]) < 1e-6
        node.sdo[0x60B2].raw = 150  # 15 % of the rated 10 N·m, times 12 through the reducer
        master.sync(3, wait_ids=(0x181,))
        data = plant.model.createData()
        m11 = pin.crba(plant.model, data, cell.truth[-1].q)[0, 0]  # armature (Im) included
        want = 0.15 * 10.0 * 12.0 / m11
        assert cell.truth[-1].ddq[0] == pytest.approx(want, rel=0.01)
        # the reported current is the offset's current: 15 % of rated torque = 150 per mille
        # of the rated torque, in thousandths of the rated current 7.5 A (kt 1.33)
        _, cur, _ = _tpdo(master, 1)
        assert cur == pytest.approx(1000 * 0.15 * 10.0 / 1.33 / 7.5, abs=1.0)
        node.sdo[0x6040].raw = 0x07  # switched on, not enabled: no offset, brake holds
        master.sync(2, wait_ids=(0x181,))
        assert cell.truth[-1].ddq[0] == 0.0 and _tpdo(master, 1)[1] == 0


def test_the_torque_offset_mapped_into_the_rpdo_reaches_the_cascade(bus, master):
    plant = _plant(["joint1"], OPEN_LOOP, friction=False)
    with SimCell(bus, [joint(1)], EDS, physics=plant, q0=np.zeros(1)) as cell:
        node = master.node(1)
        node.sdo[0x1006].raw = round(DT * 1e6)
        node.rpdo.read()
        rp = node.rpdo[1]
        rp.clear()
        rp.add_variable(0x607A)
        rp.add_variable(0x6040)
        rp.add_variable(0x60B2)
        rp.enabled = True
        node.rpdo.save()
        enable(node)
        node.nmt.state = "OPERATIONAL"
        drive = cell.drive(1)
        accels = []
        for k in range(8):
            rp["Target position"].raw = drive.position_counts
            rp["Controlword"].raw = 0x0F
            rp["Torque offset"].raw = 0 if k < 4 else -100
            rp.transmit()
            master.sync(1, wait_ids=(0x181,))
            accels.append(cell.truth[-1].ddq[0])
        m11 = pin.crba(plant.model, plant.model.createData(), cell.truth[-1].q)[0, 0]
        assert accels[2] == pytest.approx(0.0, abs=1e-6)
        assert accels[-1] == pytest.approx(-0.1 * 10.0 * 12.0 / m11, rel=0.01)


def test_a_velocity_offset_feeds_forward_and_removes_the_following_error(bus, master,
                                                                        tmp_path) -> None:
    eds = _eds_with_velocity_offset(tmp_path)
    v = 0.4
    errors = {}
    for offset in (False, True):
        plant = _plant(["joint1"], ServoGains())
        with SimCell(bus, [joint(1)], eds, physics=plant, q0=np.zeros(1)) as cell:
            node = master.node(1, eds) if 1 not in master.net else master.net[1]
            node.sdo[0x1006].raw = round(DT * 1e6)
            enable(node)
            node.nmt.state = "OPERATIONAL"
            drive = cell.drive(1)
            if offset:
                node.sdo[0x60B1].raw = round(v * drive._counts_per_rad)
            for k in range(1, 601):
                node.sdo[0x607A].raw = drive.counts_from_q(v * k * DT)
                master.sync(1, wait_ids=(0x181,))
            errors[offset] = v * 600 * DT - cell.truth[-1].q[0]
    kp = ServoGains().kp_per_s
    assert errors[False] == pytest.approx(v / kp, rel=0.1)
    assert abs(errors[True]) < 0.05 * errors[False]


def test_recorded_torque_is_the_delivered_motor_torque_times_the_gear_ratio(bus, master):
    names = ["joint1", "joint2"]
    plant = _plant(names, ServoGains())
    specs = [joint(1), joint(2)]
    q0 = np.array([0.0, -0.4])
    with SimCell(bus, specs, EDS, physics=plant, q0=q0) as cell:
        nodes = [master.node(s.node_id) for s in specs]
        for node in nodes:
            node.sdo[0x1006].raw = round(DT * 1e6)
            node.sdo[0x6072].raw = 32767
            enable(node)
            node.nmt.state = "OPERATIONAL"
        rnea_gap = []
        model = plant.model
        data = model.createData()
        for k in range(1, 121):
            for j, node in enumerate(nodes):
                target = q0[j] + 0.3 * np.sin(0.02 * k) * (1 if j == 0 else -1)
                node.sdo[0x607A].raw = cell.drive(specs[j].node_id).counts_from_q(target)
            master.sync(1, wait_ids=(0x181, 0x182))
            s = cell.truth[-1]
            for j, spec in enumerate(specs):
                _, cur, _ = _tpdo(master, spec.node_id)
                # the TPDO's current times dir * N * eta * kt is the delivered joint torque
                delivered = plant.cascade.i_act[j] * plant.cascade.k_tau[j]
                assert s.tau_true[j] == pytest.approx(delivered, abs=1e-9)
                tau_bus = cur / 1000.0 * 7.5 * 1.33 * 12.0
                assert abs(tau_bus - delivered) <= 0.5 * 7.5 * 1.33 * 12.0 / 1000 + 1e-9
            # inverse dynamics of the final state with the smooth model differs from it by
            # what the current loop and friction sticking add within the period
            rnea = pin.rnea(model, data, s.q, s.dq, s.ddq) + plant.true.fv * s.dq
            rnea_gap.append(np.abs(rnea + plant.true.fc * np.sign(s.dq) - s.tau_true))
        assert np.max(np.abs(cell.truth_arrays()["tau_true"])) > 20.0
        # not inverse dynamics: the delivered torque is what moved the joints, which the
        # rigid-body model reproduces only within the period's changes
        assert np.max(rnea_gap) > 1e-3
