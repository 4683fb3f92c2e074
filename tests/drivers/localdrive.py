"""A minimal CiA 402 peer for driver tests: a bare canopen.LocalNode plus a few callbacks.

It stands in for D2's simulator where only SDO / NMT / the state machine matter: the
controlword written by SDO moves the statusword through the CiA 402 states, 0x6060 is
mirrored to 0x6061, objects the EDS gives no default are seeded.
"""

from __future__ import annotations

import struct
from pathlib import Path

import canopen
from canopen.objectdictionary import ODArray, ODRecord, ODVariable

SW = {
    "SOD": 0x0250, "RTSO": 0x0231, "SO": 0x0233, "OE": 0x1237, "QSA": 0x0217, "FAULT": 0x0218,
    "NOT_READY": 0x0200,
}


def _next(state: str, cw: int, prev: int) -> str:
    if state == "FAULT":
        return "SOD" if cw & 0x80 and not prev & 0x80 else state
    if cw & 0x80:
        return state
    if cw & 0x02 == 0:  # disable voltage
        return "SOD" if state != "NOT_READY" else state
    if cw & 0x87 == 0x06:
        return "RTSO" if state in ("SOD", "SO", "OE") else state
    if cw & 0x8F == 0x07:
        return "SO" if state in ("RTSO", "OE") else state
    if cw & 0x8F == 0x0F:
        return "OE" if state in ("SO", "RTSO") else state
    if cw & 0x86 == 0x02:
        return {"OE": "QSA", "SO": "SOD", "RTSO": "SOD"}.get(state, state)
    return state


class LocalDrive:
    def __init__(self, channel: str, node_id: int, eds: Path, *, frozen: bool = False,
                 state: str = "SOD", position: int = 0) -> None:
        self.network = canopen.Network()
        self.network.NOTIFIER_CYCLE = 0.05
        self.node = canopen.LocalNode(node_id, str(eds))
        self.network.add_node(self.node)
        self.frozen = frozen
        self.state = state
        self.prev_cw = 0
        self.controlwords: list[int] = []
        self._seed(position)
        self.node.add_write_callback(self._on_write)
        self.network.connect(interface="virtual", channel=channel)

    def _store(self, index: int, sub: int, od: ODVariable, value: int) -> None:
        self.node.data_store.setdefault(index, {})[sub] = od.encode_raw(value)

    def _seed(self, position: int) -> None:
        od = self.node.object_dictionary
        for obj in od.values():
            subs = obj.values() if isinstance(obj, (ODRecord, ODArray)) else [obj]
            for var in subs:
                if (isinstance(var, ODVariable) and var.value is None and var.default is None
                        and var.data_type in ODVariable.STRUCT_TYPES):
                    self._store(var.index, var.subindex, var, 0)
        self._store(0x6041, 0, od[0x6041], SW[self.state])
        self._store(0x6064, 0, od[0x6064], position)

    def set_state(self, state: str) -> None:
        self.state = state
        self._store(0x6041, 0, self.node.object_dictionary[0x6041], SW[state])

    def _on_write(self, index: int, subindex: int, od: ODVariable, data: bytes) -> None:
        if index == 0x6040:
            (cw,) = struct.unpack("<H", data)
            self.controlwords.append(cw)
            if not self.frozen:
                self.set_state(_next(self.state, cw, self.prev_cw))
            self.prev_cw = cw
        elif index == 0x6060 and 0x6061 in self.node.object_dictionary and not self.frozen:
            self.node.data_store.setdefault(0x6061, {})[0] = bytes(data)

    def raw(self, index: int, sub: int = 0) -> int:
        var = self.node.object_dictionary[index]
        if isinstance(var, (ODRecord, ODArray)):
            var = var[sub]
        return int(var.decode_raw(self.node.get_data(index, sub)))

    def close(self) -> None:
        self.network.disconnect()
