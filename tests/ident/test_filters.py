"""The signal stages against known signals and noise: attenuation, phase, derivative error."""

from __future__ import annotations

import numpy as np
import pytest

from ident.prep import filters

RATE = 200.0
FC = 5.0
ORDER = 4


def _gain_and_lag(x: np.ndarray, y: np.ndarray, f: float, t: np.ndarray) -> tuple[float, float]:
    """Amplitude ratio and phase lag (rad) of ``y`` against ``x``, both sines at ``f``."""
    basis = np.column_stack([np.sin(2 * np.pi * f * t), np.cos(2 * np.pi * f * t)])
    cx = np.linalg.lstsq(basis, x, rcond=None)[0]
    cy = np.linalg.lstsq(basis, y, rcond=None)[0]
    gain = float(np.hypot(*cy) / np.hypot(*cx))
    lag = float(np.angle(complex(*cx)) - np.angle(complex(*cy)))
    return gain, (lag + np.pi) % (2 * np.pi) - np.pi


@pytest.mark.parametrize("ratio", [0.2, 0.5, 1.0, 2.0, 4.0])
def test_lowpass_has_the_squared_butterworth_magnitude_and_zero_phase(ratio: float) -> None:
    t = np.arange(4000) / RATE
    f = ratio * FC
    x = np.sin(2 * np.pi * f * t + 0.3)
    y = filters.lowpass(x, filters.butterworth(ORDER, FC, RATE))
    mid = slice(500, -500)  # away from the edges
    gain, lag = _gain_and_lag(x[mid], y[mid], f, t[mid])
    expected = 1.0 / (1.0 + ratio ** (2 * ORDER))  # |H|² of the forward-backward pass
    assert gain == pytest.approx(expected, rel=0.02, abs=2e-4)
    assert abs(lag) < 1e-3  # zero phase: no delay at any frequency


def test_lowpass_removes_white_noise_and_keeps_the_signal() -> None:
    rng = np.random.default_rng(0)
    t = np.arange(20000) / RATE
    clean = np.sin(2 * np.pi * 0.7 * t) + 0.3 * np.sin(2 * np.pi * 2.1 * t)
    noise = rng.normal(scale=0.2, size=t.size)
    y = filters.lowpass(clean + noise, filters.butterworth(ORDER, FC, RATE))
    resid = y - clean
    # the noise power left is its share below ~fc: 5 Hz of the 100 Hz band
    assert np.std(resid) < 0.2 * np.sqrt(1.2 * FC / (RATE / 2))
    assert np.std(resid) > 0.2 * np.sqrt(0.8 * FC / (RATE / 2))


def test_lowpass_works_along_the_sample_axis_of_stacked_arrays() -> None:
    rng = np.random.default_rng(1)
    x = rng.normal(size=(500, 3))
    sos = filters.butterworth(ORDER, FC, RATE)
    y = filters.lowpass(x, sos)
    for j in range(3):
        np.testing.assert_allclose(y[:, j], filters.lowpass(x[:, j], sos), rtol=1e-12)


def test_differentiate_is_second_order_and_exact_for_quadratics() -> None:
    dt = 1.0 / RATE
    t = np.arange(1000) * dt
    quad = 3.0 * t**2 - 2.0 * t + 1.0
    np.testing.assert_allclose(filters.differentiate(quad, dt), 6.0 * t - 2.0, atol=1e-9)
    w = 2 * np.pi * 2.0
    errs = []
    for h in (dt, dt / 2):
        tt = np.arange(0, 5, h)
        d = filters.differentiate(np.sin(w * tt), h)
        errs.append(np.max(np.abs(d[1:-1] - w * np.cos(w * tt[1:-1]))))
    assert errs[0] < w * (w * dt) ** 2 / 6 * 1.01  # the central-difference error bound
    assert errs[0] / errs[1] == pytest.approx(4.0, rel=0.05)  # O(dt²)


def test_differentiate_amplifies_white_noise_as_central_differences_do() -> None:
    rng = np.random.default_rng(2)
    dt = 1.0 / RATE
    e = rng.normal(scale=1e-4, size=100000)
    d = filters.differentiate(e, dt)
    # (e[k+1] - e[k-1]) / (2 dt): std sigma / (sqrt(2) dt)
    assert np.std(d[1:-1]) == pytest.approx(1e-4 / (np.sqrt(2) * dt), rel=0.02)


def test_resample_reproduces_a_smooth_signal_from_jittered_samples() -> None:
    rng = np.random.default_rng(3)
    period = 1.0 / RATE
    t = np.arange(2000) * period + rng.uniform(-0.3, 0.3, 2000) * period
    t.sort()
    x = np.column_stack([np.sin(2 * np.pi * 0.5 * t), np.cos(2 * np.pi * 1.3 * t)])
    grid = np.arange(t[0], t[-1], period)
    y = filters.resample(t, x, grid)
    truth = np.column_stack([np.sin(2 * np.pi * 0.5 * grid), np.cos(2 * np.pi * 1.3 * grid)])
    assert np.max(np.abs(y - truth)) < 2e-7  # ~ (5/384) (w h)^4 of a cubic spline
    # the naive alternative, taking each sample as if it were on the grid, is far worse
    assert np.max(np.abs(x[: grid.size] - truth)) > 1e-3


def test_preprocessing_filters_encoder_noise_out_of_the_accelerations(tmp_path, monkeypatch
                                                                      ) -> None:
    """The preprocessing's ddq of noisy positions is close to the true ddq; with its
    Butterworth stage replaced by the identity it is not (so this test has teeth)."""
    import pandas as pd

    from ident.prep.preprocess import preprocess
    from ident.session.files import read_session, write_session
    from tests.ident import simdata

    sim = simdata.sim_robot()
    traj = simdata.fourier(sim, 4)
    t = np.arange(4000) / RATE
    q = traj.sample(t)[0]
    rng = np.random.default_rng(4)
    frame, _ = simdata.make_frame(sim, traj, t)
    for i in range(6):
        frame[f"q{i + 1}"] = q[:, i] + rng.normal(scale=1e-4, size=t.size)
    path = tmp_path / "noisy.parquet"
    write_session(path, pd.DataFrame(frame), simdata.meta_for(sim, traj, RATE))
    from ident.model.robot import load_robot

    session = read_session(path, load_robot())

    def ddq_error() -> np.ndarray:
        prep = preprocess(session)
        true = traj.sample(prep.t)[2]
        return np.sqrt(np.mean((prep.ddq - true) ** 2, axis=0) / np.mean(true**2, axis=0))

    assert np.all(ddq_error() < 0.05)
    monkeypatch.setattr(filters, "lowpass", lambda x, sos, **kw: np.asarray(x))
    assert np.all(ddq_error() > 1.0)
