"""The ``ident`` command line: run, show, predict, settings precedence, one-sentence errors."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from ident.cli import main
from tests.ident import simdata

GA = ["--ga-population", "8", "--ga-generations", "3", "--seed", "4"]


@pytest.fixture(scope="module")
def produced(tmp_path_factory) -> dict[str, Any]:
    d = tmp_path_factory.mktemp("cli")
    sim = simdata.sim_robot()
    train, _ = simdata.write(d / "train.parquet", sim, 41, duration=20.0)
    val, _ = simdata.write(d / "line.parquet", sim, 42, duration=10.0)
    out = d / "out"
    code = main(["run", str(train), "--out", str(out), "--validate", f"line={val}", *GA,
                 "--quiet"])
    assert code == 0
    return {"dir": d, "train": train, "val": val, "out": out,
            "result": json.loads((out / "result.json").read_text())}


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def test_run_defaults_to_the_standstill_aware_coulomb_sign(produced) -> None:
    model = produced["result"]["methods"]["wls"]["model"]
    assert model["coulomb_sign"]["kind"] == "threshold" and model["extra"] == []
    assert "held" in model["standstill"]


def test_run_writes_result_report_and_plots(produced) -> None:
    out = produced["out"]
    res = produced["result"]
    assert (out / "report.md").is_file()
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert pngs == ["ga_fitness.png", "rms_line.png", "validation_line.png"]
    report = (out / "report.md").read_text()
    assert "![validation_line.png](validation_line.png)" in report
    assert "improvement vs WLS" in report
    ga = res["methods"]["wls-ga"]["ga"]
    assert (ga["population"], ga["generations"], ga["seed"]) == (8, 3, 4)


def test_show_prints_aligned_tables(produced, capsys) -> None:
    assert main(["show", str(produced["out"] / "result.json")]) == 0
    text = capsys.readouterr().out
    assert "Validation 'line' torque RMS" in text and "improvement vs WLS" in text
    blocks = text.split("\n\n")
    assert blocks[0].startswith("Run") and "cutoff" in blocks[0]
    block = blocks[1].splitlines()
    assert block[0].startswith("Training torque RMS")
    header, rule, *rows = block[1:]
    assert len(rows) == 6 and rows[0].split()[0] == "joint1"
    assert len({len(line) for line in [header, rule]}) == 1  # columns padded to one width
    # the numbers printed are the ones in the file
    assert float(rows[1].split()[2]) == pytest.approx(
        produced["result"]["methods"]["wls"]["train_rms"][1], rel=1e-3)


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_predict_writes_predicted_torques(produced, suffix: str, capsys) -> None:
    out = produced["dir"] / f"pred{suffix}"
    code = main(["predict", str(produced["out"] / "result.json"), str(produced["val"]),
                 "--method", "wls", "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    frame = pd.read_csv(out) if suffix == ".csv" else pd.read_parquet(out)
    assert list(frame.columns[:7]) == ["t", *(f"tau{i}_pred" for i in range(1, 7))]
    rms = np.sqrt(np.mean((frame[[f"tau{i}" for i in range(1, 7)]].to_numpy()
                           - frame[[f"tau{i}_pred" for i in range(1, 7)]].to_numpy()) ** 2,
                          axis=0))
    # the same numbers 'ident run' reported for this validation set
    np.testing.assert_allclose(rms, produced["result"]["validation"][0]["rms"]["wls"],
                               rtol=1e-6)


def test_predict_default_output_goes_next_to_the_result(produced) -> None:
    assert main(["predict", str(produced["out"] / "result.json"), str(produced["val"])]) == 0
    assert (produced["out"] / "predicted_line.parquet").is_file()


def test_predict_never_overwrites_its_input(produced, capsys) -> None:
    before = produced["val"].read_bytes()
    code = main(["predict", str(produced["out"] / "result.json"), str(produced["val"]),
                 "--out", str(produced["val"])])
    assert code == 2 and "overwrite" in _one_error_line(capsys)
    assert produced["val"].read_bytes() == before


def test_predict_unknown_method_exit_2(produced, capsys) -> None:
    code = main(["predict", str(produced["out"] / "result.json"), str(produced["val"]),
                 "--method", "rls"])
    line = _one_error_line(capsys)
    assert code == 2 and "rls" in line and "result.json" in line


def test_unknown_method_and_bad_cutoff_exit_2(produced, tmp_path: Path, capsys) -> None:
    code = main(["run", str(produced["train"]), "--out", str(tmp_path / "o"), "--methods",
                 "lasso", "--quiet"])
    assert code == 2 and "lasso" in _one_error_line(capsys)
    code = main(["run", str(produced["train"]), "--out", str(tmp_path / "o"), "--methods",
                 "ols", "--cutoff", "150", "--quiet"])
    assert code == 2 and "Nyquist" in _one_error_line(capsys)
    assert not (tmp_path / "o" / "result.json").exists()


def test_bad_validation_file_names_the_set(produced, tmp_path: Path, capsys) -> None:
    bad = tmp_path / "arc.parquet"
    bad.write_bytes(b"PAR1 nonsense")
    code = main(["run", str(produced["train"]), "--out", str(tmp_path / "o"), "--methods",
                 "ols", "--validate", f"arc={bad}", "--no-plots", "--quiet"])
    line = _one_error_line(capsys)
    assert code == 2 and "'arc'" in line and str(bad) in line


def test_settings_precedence_flags_env_file(produced, tmp_path: Path, monkeypatch) -> None:
    cfg = tmp_path / "ident.toml"
    cfg.write_text("[preprocess]\ncutoff_hz = 3.0\nfilter_order = 3\n")
    base = ["run", str(produced["train"]), "--methods", "ols", "--no-plots", "--quiet",
            "--config", str(cfg)]

    def prep(out: str, *extra: str) -> dict[str, Any]:
        assert main([*base, "--out", str(tmp_path / out), *extra]) == 0
        return json.loads((tmp_path / out / "result.json").read_text())["preprocessing"]

    p = prep("file")
    assert (p["cutoff_hz"], p["order"]) == (3.0, 3)
    monkeypatch.setenv("DYNID_CUTOFF_HZ", "4.0")
    p = prep("env")
    assert (p["cutoff_hz"], p["order"]) == (4.0, 3)
    p = prep("flag", "--cutoff", "6.0", "--filter-order", "2")
    assert (p["cutoff_hz"], p["order"]) == (6.0, 2)


def test_bad_config_file_exit_2(produced, tmp_path: Path, capsys) -> None:
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[preprocess]\ncutof_hz = 3.0\n")
    code = main(["run", str(produced["train"]), "--out", str(tmp_path / "o"), "--methods", "ols",
                 "--config", str(cfg), "--quiet"])
    line = _one_error_line(capsys)
    assert code == 2 and "cutof_hz" in line and str(cfg) in line


def test_bad_environment_value_exit_2(produced, tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.setenv("DYNID_DECIMATE", "two")
    code = main(["run", str(produced["train"]), "--out", str(tmp_path / "o"), "--methods", "ols",
                 "--quiet"])
    assert code == 2 and "DYNID_DECIMATE" in _one_error_line(capsys)


def test_output_folder_that_is_a_file_exit_2(produced, tmp_path: Path, capsys) -> None:
    f = tmp_path / "taken"
    f.write_text("keep me")
    code = main(["run", str(produced["train"]), "--out", str(f), "--methods", "ols", "--quiet"])
    assert code == 2 and "taken" in _one_error_line(capsys)
    assert f.read_text() == "keep me"


def test_predict_applies_constant_offsets_fo(produced, tmp_path: Path) -> None:
    """The contract's optional ``fo`` of a result without a ``model`` object (the 13 and
    sign(dq); ``ident run`` itself now names its standstill-aware model)."""
    res = json.loads(json.dumps(produced["result"]))
    res["methods"]["wls"].pop("model")
    plain = tmp_path / "plain.json"
    plain.write_text(json.dumps(res))
    res["methods"]["wls"]["parameters"].append({"joint": "joint2", "name": "fo", "value": 1.5})
    with_fo = tmp_path / "result.json"
    with_fo.write_text(json.dumps(res))
    args = [str(produced["val"]), "--method", "wls"]
    assert main(["predict", str(with_fo), *args, "--out", str(tmp_path / "a.parquet")]) == 0
    assert main(["predict", str(plain), *args, "--out", str(tmp_path / "b.parquet")]) == 0
    a, b = pd.read_parquet(tmp_path / "a.parquet"), pd.read_parquet(tmp_path / "b.parquet")
    np.testing.assert_allclose(a["tau2_pred"] - b["tau2_pred"], 1.5)
    np.testing.assert_allclose(a["tau1_pred"], b["tau1_pred"])


def test_predict_refuses_an_unknown_model(produced, tmp_path: Path, capsys) -> None:
    res = json.loads(json.dumps(produced["result"]))
    res["methods"]["wls"]["model"] = "stribeck"
    path = tmp_path / "result.json"
    path.write_text(json.dumps(res))
    code = main(["predict", str(path), str(produced["val"]), "--method", "wls"])
    assert code == 2 and "stribeck" in _one_error_line(capsys)


def test_unexciting_session_is_exit_1_one_sentence(tmp_path: Path, capsys) -> None:
    sim = simdata.sim_robot()
    t = np.arange(2000) / 100.0
    q0 = (sim.model.lowerPositionLimit + sim.model.upperPositionLimit) / 2
    q = np.tile(q0, (t.size, 1))
    tau = simdata.torque(sim, q, np.zeros_like(q), np.zeros_like(q))
    cols = {"t": t, **{f"q{i + 1}": q[:, i] for i in range(6)},
            **{f"tau{i + 1}": tau[:, i] for i in range(6)}}
    path = tmp_path / "still.parquet"
    from ident.session.files import write_session

    write_session(path, pd.DataFrame(cols), simdata.meta_for(sim))
    code = main(["run", str(path), "--out", str(tmp_path / "o"), "--methods", "ols", "wls",
                 "--cutoff", "5", "--quiet"])
    line = _one_error_line(capsys)
    assert code == 1 and "excite" in line
    assert not (tmp_path / "o" / "result.json").exists()


@pytest.mark.parametrize("argv", [["run"], ["run", "s.parquet", "--validate", "nolabel"],
                                  ["run", "s.parquet", "--decimate", "two"], ["fly"]])
def test_bad_command_line_is_one_sentence_exit_2(argv: list[str], capsys) -> None:
    assert main(argv) == 2
    assert "see --help" in _one_error_line(capsys)


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_predict_streams_blocks_equal_to_the_whole_session(produced, suffix: str, tmp_path: Path,
                                                           monkeypatch) -> None:
    import ident.prep.preprocess
    from ident.model.robot import load_robot
    from ident.pipeline import predict_prepared
    from ident.prep.preprocess import preprocess
    from ident.result import parameter_vector, read_result, settings_of
    from ident.session.files import read_session

    rpath = produced["out"] / "result.json"
    result = read_result(rpath)
    robot = load_robot(joints=result["robot"]["joints"])
    whole = preprocess(read_session(produced["val"], robot), settings_of(result, rpath),
                       chunk=10**9)
    pred = predict_prepared(robot, parameter_vector(result, "ols"), whole)
    monkeypatch.setattr(ident.prep.preprocess, "CHUNK", 300)  # many blocks, many writes
    out = tmp_path / f"p{suffix}"
    assert main(["predict", str(rpath), str(produced["val"]), "--method", "ols",
                 "--out", str(out)]) == 0
    frame = pd.read_csv(out) if suffix == ".csv" else pd.read_parquet(out)
    assert len(frame) == whole.samples
    np.testing.assert_array_equal(frame["t"].to_numpy(), whole.t)
    scale = np.abs(pred).max(axis=0)
    got = frame[[f"tau{i}_pred" for i in range(1, 7)]].to_numpy()
    assert np.max(np.abs(got - pred) / scale) < 1e-9
    np.testing.assert_allclose(frame[[f"tau{i}" for i in range(1, 7)]].to_numpy(), whole.tau,
                               rtol=1e-9, atol=1e-9 * np.abs(whole.tau).max())


def test_show_json_carries_the_tables_figures(produced, capsys) -> None:
    """``ident show --json``: the tables as data; the figures equal result.json's and the
    text table's (printed with four significant digits)."""
    path = str(produced["out"] / "result.json")
    assert main(["show", path]) == 0
    text = capsys.readouterr().out
    assert main(["show", path, "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    res = produced["result"]
    by_title = {t["title"]: t for t in data["tables"]}
    assert [t["title"] for t in data["tables"]] == [
        blk.splitlines()[0] for blk in text.split("\n\n") if blk.strip()
        and not blk.startswith("Warnings")]
    train = by_title["Training torque RMS (N·m)"]
    methods = list(res["methods"])
    assert train["header"] == ["joint", *methods]
    text_rows = {ln.split()[0]: ln.split()[1:] for ln in
                 text.split("\n\n")[1].splitlines()[2:] if ln.strip()}
    for k, row in enumerate(train["rows"]):
        assert row[0] == res["robot"]["joints"][k]
        for m, value in zip(methods, row[1:], strict=True):
            assert value == res["methods"][m]["train_rms"][k]
        assert text_rows[row[0]] == [f"{v:.4g}" for v in row[1:]]
    base = next(t for t in data["tables"] if t["title"].startswith("Base parameters"))
    assert [r[2] for r in base["rows"]] == res["methods"]["ols"]["base"]
    assert data["warnings"] == (res.get("warnings") or [])


@pytest.mark.parametrize("spelling", [["--methods", "ols,wls"], ["--methods", "ols", "wls"],
                                      ["--methods", "ols", "--methods", "WLS"]])
def test_methods_spellings_and_the_session_is_not_swallowed(produced, tmp_path: Path,
                                                            spelling: list[str]) -> None:
    """Comma-separated, space-separated or repeated; before the session too."""
    out = tmp_path / "o"
    code = main(["run", *spelling, str(produced["train"]), "--out", str(out), "--no-plots",
                 "--quiet"])
    assert code == 0
    assert list(json.loads((out / "result.json").read_text())["methods"]) == ["ols", "wls"]


def test_methods_then_no_session_is_a_usage_error(capsys) -> None:
    assert main(["run", "--methods", "ols", "wls"]) == 2
    line = _one_error_line(capsys)
    assert line.startswith("ident run: ") and "session" in line and "see --help" in line
