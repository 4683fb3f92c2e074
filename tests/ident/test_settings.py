"""ident.kit.settings: the one settings layer (file, DYNID_* environment, flags) both commands
use."""

from __future__ import annotations

from pathlib import Path

import pytest

from ident.errors import ConfigError
from ident.kit.settings import ENV_PREFIX, Override, nested, overrides, read_toml

VARS = {"DYNID_A": "sec.a", "DYNID_B": "sec.b", "DYNID_N": "other.n"}


def test_flags_win_over_environment_and_empty_or_none_is_unset() -> None:
    env = {"DYNID_A": "from-env", "DYNID_B": "", "DYNID_N": "3", "UNRELATED": "x"}
    got = overrides(VARS, env, {"sec.a": "from-flag", "sec.b": None})
    assert got == [
        Override("sec.a", "from-env", "environment variable DYNID_A"),
        Override("other.n", "3", "environment variable DYNID_N"),
        Override("sec.a", "from-flag", "the command line"),
    ]
    assert nested(got) == {"sec": {"a": "from-flag"}, "other": {"n": "3"}}


def test_parse_converts_or_names_the_variable() -> None:
    assert nested(overrides(VARS, {"DYNID_N": "7"}, parse={"other.n": int})) == {
        "other": {"n": 7}}
    with pytest.raises(ConfigError, match=r"^environment variable DYNID_N='seven' is not a "
                                          r"int\.$"):
        overrides(VARS, {"DYNID_N": "seven"}, parse={"other.n": int})


def test_default_environment_is_os_environ(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("DYNID_B", "b")
    assert overrides(VARS) == [Override("sec.b", "b", "environment variable DYNID_B")]


def test_every_variable_of_both_commands_has_the_prefix_and_one_meaning() -> None:
    from daq.config import ENV_VARS as DAQ_VARS
    from ident.config import ENV_TYPES
    from ident.config import ENV_VARS as IDENT_VARS

    for var in (*DAQ_VARS, *IDENT_VARS):
        assert var.startswith(ENV_PREFIX)
    assert not set(DAQ_VARS) & set(IDENT_VARS), "one DYNID_ name, two meanings"
    assert set(ENV_TYPES) == set(IDENT_VARS.values())
    with pytest.raises(ValueError, match="does not start with DYNID_"):
        overrides({"CUTOFF": "preprocess.cutoff_hz"}, {})


def test_read_toml_errors_are_one_sentence(tmp_path: Path) -> None:
    good = tmp_path / "s.toml"
    good.write_text('[preprocess]\ncutoff_hz = 3.0\n')
    assert read_toml(good, "settings file") == {"preprocess": {"cutoff_hz": 3.0}}
    bad = tmp_path / "bad.toml"
    bad.write_text("[preprocess\n")
    latin = tmp_path / "latin.toml"
    latin.write_bytes(b'a = "\xe9"\n')
    cases = {tmp_path / "absent.toml": "settings file does not exist.",
             tmp_path: "is a folder, not a settings file.",
             bad: "not valid TOML (", latin: "the settings file is not UTF-8 text."}
    for path, text in cases.items():
        with pytest.raises(ConfigError) as err:
            read_toml(path, "settings file")
        msg = str(err.value)
        assert msg.startswith(f"{path}: ") and text in msg and len(msg.splitlines()) == 1


def test_both_commands_read_through_it(tmp_path: Path) -> None:
    """daq's cell file and ident's settings file give the same sentence for one fault."""
    from daq.config import load_config as daq_load
    from ident.config import env_overrides
    from ident.config import load_config as ident_load

    missing = tmp_path / "none.toml"
    with pytest.raises(ConfigError, match="configuration file does not exist"):
        daq_load(missing, env={})
    with pytest.raises(ConfigError, match="settings file does not exist"):
        ident_load(missing)
    assert env_overrides({"DYNID_CUTOFF_HZ": "4", "DYNID_SEED": "2", "DYNID_TRIM_S": ""}) == {
        "preprocess": {"cutoff_hz": 4.0}, "ga": {"seed": 2}}
