"""ident.estimators.ga: Equation 8, the search box, elitism, reproducibility."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ident.errors import ConfigError
from ident.estimators import Estimate, GASettings, ols, wls, wls_ga
from ident.estimators.ga import decode_eq8, encode, search_box
from ident.estimators.lsq import JointLSQ, LSQBuilder


def test_decode_eq8_hand_computed() -> None:
    # l = 3, R = 0, T = 7: genes (b1, b2, b3) = (1, 0, 1) -> 1 + 4 = 5
    assert decode_eq8(np.array([[1, 0, 1]]), np.array([0.0]), np.array([7.0]))[0] == 5.0
    # l = 2, R = -1, T = 1: (1, 1) -> 3 -> T;  (0, 1) -> 2 -> -1 + 2/3*2;  (0, 0) -> R
    out = decode_eq8(np.array([[1, 1], [0, 1], [0, 0]]), np.full(3, -1.0), np.full(3, 1.0))
    np.testing.assert_allclose(out, [1.0, 1.0 / 3.0, -1.0], rtol=0, atol=1e-15)
    # batch of two individuals of two genes, l = 4, R = (0, 10), T = (15, 40)
    genes = np.array([[[0, 0, 0, 1], [1, 0, 0, 0]], [[1, 1, 1, 1], [0, 1, 1, 0]]])
    out = decode_eq8(genes, np.array([0.0, 10.0]), np.array([15.0, 40.0]))
    np.testing.assert_allclose(out, [[8.0, 12.0], [15.0, 22.0]], rtol=1e-15)


def test_encode_round_trip() -> None:
    k = np.array([[0, 1, 5, 2**17 - 1, 2**16]])
    genes = encode(k, 17)
    assert genes.shape == (1, 5, 17) and genes.dtype == np.uint8
    assert genes[0, 4].tolist() == [0] * 16 + [1]  # 2^(l-1): only the most significant bit
    np.testing.assert_array_equal(genes.astype(np.int64) @ (1 << np.arange(17)), k)


def test_box_places_seed_on_the_grid_and_matches_eq8() -> None:
    beta = np.array([1.234567, -0.5, 0.0, 3e-4])
    std = np.array([0.01, 0.2, 0.0, 1e-7])
    seed = Estimate("wls", beta, std, 0.0, {})
    s = GASettings(gene_bits=17)
    box = search_box(seed, s)
    mid = encode(np.full(4, 2**16), 17)[None]
    assert np.array_equal(box.decode(mid)[0], beta)  # bit for bit
    # half-width: 3 std, floored at 1 % of |beta| (first one) and at abs_floor (last two)
    width = box.upper - box.lower
    expect = 2 * 3 * np.array([0.01234567, 0.2, 1e-6, 3e-6]) * (1 - 2.0**-17)
    np.testing.assert_allclose(width, expect, rtol=1e-12)
    assert np.all(box.lower < beta) and np.all(beta < box.upper)
    genes = np.random.default_rng(0).integers(0, 2, size=(50, 4, 17), dtype=np.uint8)
    np.testing.assert_allclose(box.decode(genes), decode_eq8(genes, box.lower, box.upper),
                               rtol=1e-12, atol=1e-15)


@pytest.fixture(scope="module")
def problem() -> tuple[JointLSQ, Estimate]:
    """A small linear problem with joint-dependent noise; seed = its WLS estimate."""
    rng = np.random.default_rng(4)
    n, r, N = 3, 8, 400
    yb = rng.normal(size=(N, n, r))
    beta = rng.normal(size=r)
    tau = yb @ beta + rng.normal(size=(N, n)) * np.array([0.5, 0.05, 0.2])
    b = LSQBuilder(n, r)
    b.add(yb, tau)
    lsq = b.build()
    return lsq, wls(lsq)


def _fitness(lsq: JointLSQ, beta: np.ndarray) -> float:
    return 1.0 / (1.0 + float(np.sqrt(np.sum(lsq.residual_ss(beta)))))


def test_best_fitness_monotone_and_not_below_seed(problem) -> None:
    lsq, seed = problem
    s = GASettings(generations=60)
    est = wls_ga(lsq, seed, s)
    hist = np.array(est.extra["best_fitness"])
    assert hist.size == s.generations + 1
    assert np.all(np.diff(hist) >= 0.0)
    assert est.extra["seed_fitness"] == pytest.approx(_fitness(lsq, seed.base), rel=1e-12)
    assert hist[-1] >= est.extra["seed_fitness"]
    assert _fitness(lsq, est.base) == pytest.approx(hist[-1], rel=1e-12)
    assert est.method == "wls-ga" and est.base_std is None
    assert np.all(est.base >= np.array(est.extra["box_lower"]))
    assert np.all(est.base <= np.array(est.extra["box_upper"]))
    assert est.extra["population"] == 60 and est.extra["gene_bits"] == 17


def test_ga_improves_a_poor_seed(problem) -> None:
    """Started off the optimum (seed shifted by 1.5 std), the GA must find better points."""
    lsq, good = problem
    assert good.base_std is not None
    poor = dataclasses.replace(good, base=good.base + 1.5 * good.base_std)
    est = wls_ga(lsq, poor, GASettings())
    hist = est.extra["best_fitness"]
    assert hist[-1] > hist[0]
    assert _fitness(lsq, est.base) > _fitness(lsq, poor.base)


def test_unweighted_fitness_moves_toward_ols(problem) -> None:
    """WLS minimises the weighted norm; the unweighted GA fitness prefers the OLS side."""
    lsq, seed = problem
    est = wls_ga(lsq, seed, GASettings(box=1.0, generations=120))
    f_ols = _fitness(lsq, ols(lsq).base)
    assert _fitness(lsq, seed.base) <= _fitness(lsq, est.base) <= f_ols


def test_reproducible_from_seed(problem) -> None:
    lsq, seed = problem
    a = wls_ga(lsq, seed, GASettings(generations=30, seed=1))
    b = wls_ga(lsq, seed, GASettings(generations=30, seed=1))
    c = wls_ga(lsq, seed, GASettings(generations=30, seed=2))
    np.testing.assert_array_equal(a.base, b.base)
    assert a.extra["best_fitness"] == b.extra["best_fitness"]
    assert a.extra["best_fitness"] != c.extra["best_fitness"] or not np.array_equal(a.base, c.base)


def test_weighted_fitness_cannot_beat_wls(problem) -> None:
    lsq, seed = problem
    est = wls_ga(lsq, seed, GASettings(fitness="weighted", generations=40))
    hist = est.extra["best_fitness"]
    # WLS is the exact optimum of the weighted norm: the GA can only keep it (up to rounding)
    assert hist[-1] == pytest.approx(hist[0], rel=1e-9)
    with pytest.raises(ConfigError, match="sigma"):
        wls_ga(lsq, ols(lsq), GASettings(fitness="weighted"))


@pytest.mark.parametrize(
    "kwargs",
    [{"population": 1}, {"gene_bits": 0}, {"gene_bits": 60}, {"crossover": 1.5},
     {"mutation": -0.1}, {"box": 0.0}, {"fitness": "rms"}, {"generations": -1}],
)
def test_bad_settings(kwargs) -> None:
    with pytest.raises(ConfigError, match="GA settings"):
        GASettings(**kwargs)


def test_without_elitism_returns_best_ever(problem) -> None:
    lsq, seed = problem
    est = wls_ga(lsq, seed, GASettings(elitism=False, generations=30))
    hist = est.extra["best_fitness"]
    assert len(hist) == 31
    assert _fitness(lsq, est.base) == pytest.approx(max(hist), rel=1e-12)


def test_progress_goes_to_stderr(problem, capsys) -> None:
    lsq, seed = problem
    wls_ga(lsq, seed, GASettings(generations=3), progress=True)
    captured = capsys.readouterr()
    assert captured.out == "" and "wls-ga" in captured.err
