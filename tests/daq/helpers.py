"""Shared helpers of the daq tests: fake cycle samples, session reading."""

from __future__ import annotations

import importlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures" / "rh06"


@dataclass
class FakeSample:
    cycle: int
    t: float
    q_cmd: np.ndarray
    q: np.ndarray
    enc: np.ndarray
    cur: np.ndarray
    tau: np.ndarray
    status: np.ndarray
    valid: np.ndarray


def fake_samples(n_cycles: int, n: int = 6, seed: int = 0, drop_every: int = 0) -> list[FakeSample]:
    """Seeded small motions (well inside the RH06 limits); every ``drop_every``-th
    cycle drive 2 does not answer (NaN, valid False)."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n_cycles):
        q = 0.1 * np.sin(0.01 * k + np.arange(n)) + 1e-4 * rng.standard_normal(n)
        q[1] -= 1.2
        valid = np.ones(n, bool)
        enc = np.round(q * 131072 * 12 / (2 * np.pi))
        cur = rng.standard_normal(n)
        tau = 10 * cur
        status = np.full(n, 0x1237, float)
        if drop_every and k % drop_every == drop_every - 1:
            valid[1] = False
            for a in (q, enc, cur, tau, status):
                a[1] = np.nan
        out.append(FakeSample(k, k / 1000.0, q.copy(), q, enc, cur, tau, status, valid))
    return out


def session_meta(path: Path) -> dict[str, Any]:
    md = pq.read_schema(path).metadata
    return dict(json.loads(md[b"dynid"]))


def read_session_checked(path: Path, n_joints: int = 6) -> Any:
    """Read with ``ident.session.files.read_session`` when it exists (the contract's reader);
    else with pyarrow plus the contract's basic checks."""
    try:
        session_mod = importlib.import_module("ident.session.files")
        model_mod = importlib.import_module("ident.model.robot")
        read = session_mod.read_session
        load = model_mod.load_robot
    except (ImportError, AttributeError):
        read = None
    frame = pq.read_table(path).to_pandas()
    meta = session_meta(path)
    assert meta["format"] == "dynid.session/1"
    assert frame["t"].iloc[0] == 0.0
    assert np.all(np.diff(frame["t"].to_numpy()) > 0)
    for i in range(1, n_joints + 1):
        for c in ("q", "tau"):
            col = frame[f"{c}{i}"].to_numpy()
            assert np.all(np.isfinite(col[frame["valid"].to_numpy()]))
    if read is not None:
        read(path, load(FIXTURES / "rh06.urdf"))
    return frame
