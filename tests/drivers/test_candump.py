import can
import pytest

from drivers.bus.candump import CandumpListener
from drivers.errors import ConfigurationError


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_each_format_round_trips(tmp_path, suffix):
    path = tmp_path / f"bus{suffix}"
    dump = CandumpListener(path)
    dump.on_message_received(can.Message(arbitration_id=0x181, data=b"\x01\x02\x03",
                                         is_extended_id=False, timestamp=1000.0))
    dump.log_sent(0x80, b"")
    dump.log_sent(0x201, b"\x10\x20\x30\x40\x0f\x00")
    dump.stop()
    dump.stop()  # idempotent
    dump.on_message_received(can.Message(arbitration_id=0x1, data=b""))  # ignored once stopped
    frames = [(m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(path))]
    assert frames == [(0x181, b"\x01\x02\x03"), (0x80, b""), (0x201, b"\x10\x20\x30\x40\x0f\x00")]
    assert dump.frames == 3


def test_refuses_unknown_suffix_and_existing_file(tmp_path):
    with pytest.raises(ConfigurationError, match=r"\.log"):
        CandumpListener(tmp_path / "bus.csv")
    existing = tmp_path / "old.log"
    existing.write_text("keep me\n")
    with pytest.raises(ConfigurationError, match="already exists"):
        CandumpListener(existing)
    assert existing.read_text() == "keep me\n"
