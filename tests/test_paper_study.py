"""The shortened paper study (``bench/paper_study.py --short``) keeps its invariants.

Two noise draws per preset, two GA seeds, five generations, 5 s Fourier sessions, a
one-leg line and a 90° arc, every session a real ``daq record --sim`` run. Checked: the
three validation sets exist and were validated, every cell of Tables 2 and 3 is finite,
the GA's best training fitness is never below its WLS seed's, the well-excited base
parameters of the ideal cell lie near the truth, and (once the plant of issue 20 has
landed) the realistic preset's effects are in the recorded torque.

Tolerance for the base parameters: ``TOL_PCT`` of the true value, for the base parameters
whose WLS relative standard deviation is below 2 % in both draws. On the plant's ``ideal``
preset (issue 20) 15 %: measured 3.6-6.7 % on these short sessions (the full study:
``docs/study/parameters_ideal.md``), the rest is margin for two noise draws. Before the
plant, today's simulator
computes the "measured" torque with its servo filter's end-of-period acceleration, which
is 0.878 times the acceleration of the recorded motion (``docs/study/README.md``): every
inertia term comes out about 12 % low, more where the short, fast sessions mix several
inertias in one base parameter. ``TOL_PCT`` covers that and nothing much more: a wrong
truth mapping, a wrong sign or a wrong joint order is off by far more.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from bench.study import recordings, report
from bench.study.analysis import family
from bench.study.stats import improvement, method_order, pooled
from bench.study.study import StudyConfig, run_study

pytestmark = pytest.mark.slow

TOL_PCT = {"today": 35.0, "ideal": 15.0}


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("study")
    presets = (("ideal", "realistic") if recordings.preset_supported()
               else (recordings.TODAY,))
    cfg = StudyConfig(out=tmp / "out", work=tmp / "work", seed=3, presets=presets,
                      replicates=2, ga_seeds=2, generations=5, jobs=2, short=True,
                      excitation=False)
    run = run_study(cfg)
    return cfg, run.summary, run.sets


def test_three_validation_sets_exist_and_were_validated(study) -> None:
    cfg, _, by_preset = study
    for preset, sets in by_preset.items():
        for rep, s in enumerate(sets):
            for label in ("fourier", "line", "arc"):
                assert (cfg.work / preset / f"rep{rep}" / f"{label}.parquet").exists()
                assert set(s.val_rms[label]) == set(s.base)
    assert (cfg.out / "README.md").exists() and (cfg.out / "study.json").exists()


def test_every_table_cell_is_finite(study) -> None:
    cfg, _, by_preset = study
    for preset, sets in by_preset.items():
        for m in method_order(sets):
            for label in ("fourier", "line", "arc"):
                assert all(c.finite for c in pooled(sets, m, label))
                if m != "wls":
                    assert all(c.finite for c in improvement(sets, m, label))
        text = (cfg.out / f"tables_{preset}.md").read_text()
        assert "nan" not in text.lower() and "inf" not in text.lower()
        assert text.count("| 6 |") == 6  # joints 1-6 of three trajectories, both tables


def test_ga_training_fitness_never_below_its_wls_seed(study) -> None:
    _, _, by_preset = study
    keys = 0
    for sets in by_preset.values():
        for s in sets:
            for key, (seed_fit, best_fit) in s.ga_fitness.items():
                keys += 1
                assert best_fit >= seed_fit, key
            # the seed of wls-ga is WLS itself: its Eq. 7 fitness from WLS's residual
            wls_norm = float(np.sqrt(np.sum(s.train_rms["wls"] ** 2 * s.samples)))
            for key, (seed_fit, _) in s.ga_fitness.items():
                if family(key) == "wls-ga":
                    assert seed_fit == pytest.approx(1.0 / (1.0 + wls_norm), rel=1e-9)
    assert keys == sum(2 * 2 * len(sets) for sets in by_preset.values())


def test_well_excited_base_parameters_of_the_ideal_cell_near_the_truth(study) -> None:
    _, _, by_preset = study
    preset = "ideal" if "ideal" in by_preset else recordings.TODAY
    sets = by_preset[preset]
    good = report.well_excited(sets)
    assert good.sum() >= 10  # friction, first moments, the large inertias
    truth = sets[0].truth
    est = np.mean([s.base["wls"] for s in sets], axis=0)
    err_pct = 100.0 * np.abs(est - truth) / np.maximum(np.abs(truth), 1e-12)
    bad = [(sets[0].base_names[i], round(float(err_pct[i]), 1))
           for i in np.flatnonzero(good & (err_pct > TOL_PCT[preset]))]
    assert not bad


def test_realistic_preset_effects_in_the_recorded_torque(study) -> None:
    cfg, _, by_preset = study
    if "realistic" not in by_preset:
        pytest.skip("daq record has no --sim-preset yet (the plant of issue 20 has not "
                    "landed on this branch)")
    import pyarrow.parquet as pq

    for preset in ("ideal", "realistic"):
        meta = json.loads(pq.read_schema(cfg.work / preset / "rep0" / "train.parquet")
                          .metadata[b"dynid"])
        assert meta["sim"]["preset"] == preset
        assert bool(meta["sim"]["effects_on"]) == (preset == "realistic")
    # the unmodelled effects (Stribeck, asymmetric and load-dependent friction, ripple,
    # offset, coloured noise, ADC) are in the recorded torque: the best linear fit of the
    # model leaves far more of it on every joint than on the ideal plant
    ideal = np.mean([s.train_rms["wls"] for s in by_preset["ideal"]], axis=0)
    real = np.mean([s.train_rms["wls"] for s in by_preset["realistic"]], axis=0)
    assert np.all(real > 1.5 * ideal), (real, ideal)
