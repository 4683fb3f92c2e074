"""daq.config: every bad value names its key; flags > environment > file."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from daq.config import DEFAULT_CONFIG, load_config
from daq.errors import ConfigError

FIXTURE = DEFAULT_CONFIG.parent


@pytest.fixture()
def cfg_dir(tmp_path: Path) -> Path:
    """A copy of the RH06 cell config in a temp folder, with its URDF and an EDS."""
    (tmp_path / "rh06.urdf").write_text((FIXTURE / "rh06.urdf").read_text())
    (tmp_path / "gsk_150sjtrg.eds").write_text("[FileInfo]\n")
    (tmp_path / "cell.toml").write_text(DEFAULT_CONFIG.read_text())
    return tmp_path


def _edit(path: Path, old: str, new: str, count: int = 1) -> None:
    text = path.read_text()
    assert old in text, old
    path.write_text(text.replace(old, new, count))


def test_loads_fixture_values(cfg_dir: Path) -> None:
    c = load_config(cfg_dir / "cell.toml", env={})
    assert c.path == (cfg_dir / "cell.toml").resolve()
    assert c.robot_urdf == (cfg_dir / "rh06.urdf").resolve()
    assert c.eds == (cfg_dir / "gsk_150sjtrg.eds").resolve()
    assert c.bus.interface == "virtual" and c.bus.channel == "dynid-cell"
    assert c.bus.bitrate == 1_000_000
    assert c.rate_hz == 200.0 and c.margin == 0.05 and c.approach_speed == 0.10
    assert (c.heartbeat_period_ms, c.heartbeat_timeout_ms) == (50, 200)
    assert [j.node_id for j in c.joints] == [1, 2, 3, 4, 5, 6]
    assert c.joints[1].direction == -1
    assert c.joints[0].ddq_max == pytest.approx(math.radians(135.0))
    assert c.joints[3].gear_ratio == 50.0
    assert c.eds_for(c.joints[0]) == c.eds


BAD = [
    ('interface = "virtual"', 'interface = "usb"', "bus.interface"),
    ("rate_hz = 200.0", "rate_hz = -5.0", "cell.rate_hz"),
    ("rate_hz = 200.0", 'rate_hz = "fast"', "cell.rate_hz"),
    ("gear_ratio = 12.0", "gear_ratio = -12.0", "joints[0].gear_ratio"),
    ("direction = -1", "direction = 2", "joints[1].direction"),
    ("node_id = 2", "node_id = 1", "joints[1].node_id"),
    ("node_id = 3", "node_id = 300", "joints[2].node_id"),
    ('urdf = "rh06.urdf"', 'urdf = "missing.urdf"', "robot.urdf"),
    ('eds = "gsk_150sjtrg.eds"', 'eds = "nope.eds"', "cell.eds"),
    ("margin = 0.05", "margin = -0.1", "cell.margin"),
    ("approach_speed = 0.10", "approach_speed = 1.5", "cell.approach_speed"),
    ("kt_nm_per_a = 1.33", "kt_nm_per_a = true", "joints[0].kt_nm_per_a"),
    ("counts_per_rev = 131072", "counts_per_rev = 1.5", "joints[0].counts_per_rev"),
    ("heartbeat_timeout_ms = 200", "heartbeat_timeout_ms = 20", "cell.heartbeat_timeout_ms"),
    ("ddq_max_deg_s2 = 135.0", "ddq_max_deg_s2 = 0.0", "joints[0].ddq_max_deg_s2"),
    ("bitrate = 1000000", "bitrate = 1000000\nbaud = 5", "bus.baud"),
    ('name = "joint1"', 'name = "joint1"\ncolour = "red"', "joints[0].colour"),
    ('name = "joint2"', 'name = "joint1"', "joints[1].name"),
    ("[cell]", "[cel]\nx = 1\n[cell]", "cel"),
]


@pytest.mark.parametrize(("old", "new", "key"), BAD, ids=[b[2] for b in BAD])
def test_bad_value_names_file_and_key(cfg_dir: Path, old: str, new: str, key: str) -> None:
    path = cfg_dir / "cell.toml"
    _edit(path, old, new)
    with pytest.raises(ConfigError) as info:
        load_config(path, env={})
    msg = str(info.value)
    assert str(path.resolve()) in msg
    assert f"'{key}'" in msg
    assert "\n" not in msg


def test_not_toml_and_missing_file(cfg_dir: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(cfg_dir / "absent.toml", env={})
    (cfg_dir / "cell.toml").write_text("[bus\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(cfg_dir / "cell.toml", env={})


def test_no_joints(cfg_dir: Path) -> None:
    path = cfg_dir / "cell.toml"
    path.write_text(path.read_text().split("[[joints]]")[0])
    with pytest.raises(ConfigError, match=re.escape("'joints'")):
        load_config(path, env={})


def test_precedence_flags_env_file(cfg_dir: Path) -> None:
    path = cfg_dir / "cell.toml"
    env = {"DYNID_BUS_CHANNEL": "from-env", "DYNID_RATE_HZ": "350", "DYNID_BUS_INTERFACE": "slcan"}
    c = load_config(path, env=env)
    assert (c.bus.channel, c.rate_hz, c.bus.interface) == ("from-env", 350.0, "slcan")
    c = load_config(path, env=env, overrides={"bus.channel": "from-flag", "cell.rate_hz": None})
    assert (c.bus.channel, c.rate_hz) == ("from-flag", 350.0)
    c = load_config(path, env={}, overrides={"cell.rate_hz": 500})
    assert c.rate_hz == 500.0 and c.bus.channel == "dynid-cell"


def test_bad_env_value_names_key(cfg_dir: Path) -> None:
    with pytest.raises(ConfigError, match=re.escape("'cell.rate_hz'")):
        load_config(cfg_dir / "cell.toml", env={"DYNID_RATE_HZ": "abc"})


def test_config_path_from_env(cfg_dir: Path) -> None:
    c = load_config(None, env={"DYNID_CONFIG": str(cfg_dir / "cell.toml")})
    assert c.folder == cfg_dir.resolve()


def test_per_joint_eds_relative_to_file(cfg_dir: Path) -> None:
    (cfg_dir / "other.eds").write_text("[FileInfo]\n")
    path = cfg_dir / "cell.toml"
    _edit(path, 'name = "joint3"', 'name = "joint3"\neds = "other.eds"')
    c = load_config(path, env={})
    assert c.joints[2].eds == (cfg_dir / "other.eds").resolve()
    assert c.eds_for(c.joints[2]) == c.joints[2].eds


def test_path_override_relative_to_working_folder(cfg_dir: Path, tmp_path: Path,
                                                  monkeypatch) -> None:
    other = tmp_path / "elsewhere"
    other.mkdir()
    (other / "robot.urdf").write_text((FIXTURE / "rh06.urdf").read_text())
    monkeypatch.chdir(other)
    c = load_config(cfg_dir / "cell.toml", env={"DYNID_URDF": "robot.urdf"})
    assert c.robot_urdf == (other / "robot.urdf").resolve()
    with pytest.raises(ConfigError, match=re.escape("'robot.urdf'")):
        load_config(cfg_dir / "cell.toml", env={}, overrides={"robot.urdf": "missing.urdf"})


@pytest.mark.parametrize(("bitrate", "limit"), [(1_000_000, 599), (500_000, 296)])
def test_rate_above_what_the_bus_carries_is_refused(cfg_dir: Path, bitrate: int,
                                                    limit: int) -> None:
    # daq/busload.py: six drives, the latch frame and the master's heartbeat carry at most
    # ~599 Hz at 1 Mbit/s, ~296 Hz at 500 kbit/s (638 / 316 without the latch frame)
    over = {"bus.interface": "socketcan", "bus.bitrate": bitrate}
    load_config(cfg_dir / "cell.toml", env={}, overrides={**over, "cell.rate_hz": limit - 1})
    with pytest.raises(ConfigError) as e:
        load_config(cfg_dir / "cell.toml", env={}, overrides={**over, "cell.rate_hz": limit + 2})
    text = str(e.value)
    assert "'cell.rate_hz'" in text and f"{bitrate} bit/s" in text
    assert text.endswith(".") and ". " not in text  # one sentence
    assert f"at most {limit} Hz" in text
    # the virtual bus's bitrate is nominal: nothing to refuse there
    load_config(cfg_dir / "cell.toml", env={}, overrides={"cell.rate_hz": 1000})


def test_supervision_table_and_joint_identity(cfg_dir: Path) -> None:
    _edit(cfg_dir / "cell.toml", "consumer_time_ms = 250", "consumer_time_ms = 150")
    _edit(cfg_dir / "cell.toml", "following_error_rad = 0.1",
          "following_error_rad = 0.1\nquick_stop_decel_deg_s2 = 90.0\nproduct_code = 0x150100")
    c = load_config(cfg_dir / "cell.toml", env={})
    assert c.supervision.consumer_time_ms == 150 and c.supervision.quick_stop_option == 6
    assert c.joints[0].quick_stop_decel == pytest.approx(math.pi / 2)
    assert c.joints[0].product_code == 0x150100 and c.joints[1].product_code is None


@pytest.mark.parametrize(
    ("old", "new", "what"),
    [
        ("consumer_time_ms = 250", "consumer_time_ms = 10", "consumer heartbeat time"),
        ("master_node_id = 127", "master_node_id = 3", "master_node_id"),
        ("quick_stop_option = 6", "quick_stop_option = 12", "0x605A"),
        ("quick_stop_option = 6", "quick_stop_optoin = 6", "is unknown"),
    ],
)
def test_bad_supervision_one_sentence(cfg_dir: Path, old: str, new: str, what: str) -> None:
    _edit(cfg_dir / "cell.toml", old, new)
    with pytest.raises(ConfigError, match=what):
        load_config(cfg_dir / "cell.toml", env={})


def test_cpu_latency_request_absent_zero_flag_and_bad(cfg_dir: Path) -> None:
    path = cfg_dir / "cell.toml"
    assert load_config(path, env={}).cpu_latency_us is None  # absent: nothing requested
    assert load_config(path, env={}, overrides={"cell.cpu_latency_us": 0}).cpu_latency_us == 0
    _edit(path, "[cell]\n", "[cell]\ncpu_latency_us = 10\n")
    assert load_config(path, env={}).cpu_latency_us == 10
    assert load_config(path, env={}, overrides={"cell.cpu_latency_us": None}).cpu_latency_us == 10
    _edit(path, "cpu_latency_us = 10", "cpu_latency_us = -5")
    with pytest.raises(ConfigError, match=r"'cell.cpu_latency_us' must be at least 0"):
        load_config(path, env={})


def test_rate_above_what_the_slcan_adapter_and_link_carry_is_refused(cfg_dir: Path) -> None:
    """``[bus] max_rate_hz`` (what bench/daq_bench.py measured) and a UART's baud rate
    bound the rate over an slcan adapter, each refused in one sentence."""
    over = {"bus.interface": "slcan", "bus.channel": "socket://127.0.0.1:5000",
            "bus.max_rate_hz": 250.0}
    c = load_config(cfg_dir / "cell.toml", env={}, overrides={**over, "cell.rate_hz": 250})
    assert c.bus_max_rate_hz == 250.0
    with pytest.raises(ConfigError) as e:
        load_config(cfg_dir / "cell.toml", env={}, overrides={**over, "cell.rate_hz": 251})
    text = str(e.value)
    assert "'cell.rate_hz'" in text and "up to 250 Hz only" in text and "daq_bench" in text
    assert text.endswith(".") and ". " not in text
    # six drives over a 115200 baud UART (11520 chars/s): to the host 6 stamped TPDO
    # lines (26 chars) and the latch line (18) per cycle, besides the heartbeats
    # (6 x 12 chars every 50 ms): (11520 - 1440) / 174 = 57.9 Hz
    uart = {"bus.interface": "slcan", "bus.channel": "/dev/ttyUSB0@115200"}
    load_config(cfg_dir / "cell.toml", env={}, overrides={**uart, "cell.rate_hz": 57})
    with pytest.raises(ConfigError) as e:
        load_config(cfg_dir / "cell.toml", env={}, overrides={**uart, "cell.rate_hz": 58})
    assert "115200 baud" in str(e.value) and "at most 57 Hz" in str(e.value)
    # a USB adapter's baud is nominal: not given, nothing computed
    load_config(cfg_dir / "cell.toml", env={},
                overrides={"bus.interface": "slcan", "bus.channel": "/dev/ttyACM0",
                           "cell.rate_hz": 500})
