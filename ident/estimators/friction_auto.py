"""``--friction auto``: each joint's friction model chosen by cross-validation.

The family is the project's (:mod:`ident.model.friction`): a Coulomb sign (``sign``,
``threshold``, ``tanh``; one for the whole robot, as the preprocessing and the result's
``model`` have one), and per joint any of a constant ``offset``, direction-dependent
Coulomb levels (``asymmetric``) and a ``stribeck`` term with its velocity ``vs`` from a
log-spaced grid, refined between the grid's points.

Speed: the rigid-body regressor is built once. One streaming pass accumulates, per
fold (interleaved blocks of a few seconds,
:meth:`ident.estimators.crossval.FoldBuilders.block_length`), the least-squares factors
of a *superset* of columns: the rigid base columns (every base column but the Coulomb
ones) and, on each joint's own row, every candidate friction column
(:meth:`AutoFriction.candidates`: for each sign ``s`` and ``|s|``, the Stribeck column of
every grid ``vs`` once for all signs (:attr:`AutoFriction.stribeck_kind`), filtered like
the torque, plus the offset's ones). Every candidate model is a linear combination of
those columns (a ``vs`` between grid points too: :meth:`AutoFriction.stribeck_weights`),
so its problem is a projection of the factors
(:func:`ident.estimators.lsq_select.project`), never another pass.

Selection (why cross-validation rather than an information criterion: the residual of
filtered, oversampled torque is coloured, so the sample count overstates the
information and AIC/BIC under-penalise; held-out blocks far longer than the residual's
correlation time do not care): for each sign, joints in order, each joint's options are
scored by the held-out RMS of that joint (WLS on the other folds, the other joints at
their current choice); the simplest option within one standard error (over the folds)
of the best, or within :attr:`AutoFriction.min_gain` or :attr:`AutoFriction.resolution`
of it, wins. The sign whose choices give the lowest mean held-out RMS relative to each
joint's torque RMS is chosen. :func:`select` returns the choice, and
:meth:`Choice.record` the result's ``friction_selection`` object (choice, score,
runners-up).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg

from ident.estimators.lsq import JointLSQ
from ident.model.friction import DEFAULT_V0, FrictionModel
from ident.model.params import I_FC, N_PARAMS

__all__ = ["AutoFriction", "Choice", "JointChoice", "Superset", "parse_friction_spec", "select"]


@dataclass(frozen=True)
class AutoFriction:
    """What ``--friction auto`` chooses from.

    Attributes:
        kinds: Coulomb signs tried.
        v0: velocity scale of the threshold and tanh signs (rad/s).
        vs_grid: Stribeck velocities tried (rad/s).
        folds: cross-validation folds.
        block_s: length of the folds' interleaved blocks (s;
            :meth:`ident.estimators.crossval.FoldBuilders.block_length`).
        min_gain: besides the one-standard-error rule, a richer option within this
            fraction of the best option's held-out RMS is not chosen over a simpler one
            (kept small: a term that acts only at standstill, such as an offset beside
            direction-dependent levels, moves the RMS of the whole recording by 1-2 %
            however well the data determine it, and leaving it out biases the rigid-body
            estimates that the standstill's torque informs).
        resolution: nor one whose held-out RMS is lower by at most this fraction of the
            joint's torque RMS (differences of noise-free data's round-off and filter
            residue, which any extra column fits a little).
    """

    kinds: tuple[str, ...] = ("sign", "threshold", "tanh")
    v0: float = DEFAULT_V0
    vs_grid: tuple[float, ...] = tuple(float(x) for x in np.geomspace(0.01, 1.0, 10))
    folds: int = 4
    block_s: float = 2.0
    min_gain: float = 0.01
    resolution: float = 1e-4

    @property
    def stribeck_kind(self) -> str:
        """The sign of the Stribeck candidates, shared by every kind (``tanh`` when tried):
        they differ from a kind's own ``s(dq)·exp(-(dq/vs)²)`` only where ``|dq|`` is
        within a few ``v0``, that is at standstill and at reversals, where the kind's own
        Coulomb column carries the difference. The smooth sign is the one that is near 0
        over the whole of a standstill (the threshold sign is the velocity estimate's
        dither for its first :data:`ident.model.friction.HOLD_WINDOW_S`, where
        ``exp(-(dq/vs)²)`` is 1)."""
        return "tanh" if "tanh" in self.kinds else self.kinds[0]

    @property
    def per_kind(self) -> int:
        return 2

    @property
    def own_width(self) -> int:
        """Own candidate columns per joint: the offset's ones, per sign s and |s|, then the
        shared Stribeck columns."""
        return 1 + len(self.kinds) * self.per_kind + len(self.vs_grid)

    def candidates(self) -> list[tuple[str, float, str, float | None]]:
        """The preprocessing's candidate columns ``(kind, v0, what, vs)`` in own order
        (after the offset column, which is not built)."""
        out: list[tuple[str, float, str, float | None]] = []
        for kind in self.kinds:
            v0 = 0.0 if kind == "sign" else self.v0
            out.append((kind, v0, "sign", None))
            out.append((kind, v0, "abs", None))
        sk = self.stribeck_kind
        sv0 = 0.0 if sk == "sign" else self.v0
        out += [(sk, sv0, "stribeck", float(v)) for v in self.vs_grid]
        return out

    def col_s(self, ki: int) -> int:
        return 1 + ki * self.per_kind

    def col_a(self, ki: int) -> int:
        return 2 + ki * self.per_kind

    def col_st(self, g: int) -> int:
        return 1 + len(self.kinds) * self.per_kind + g

    def stribeck_weights(self, pos: float) -> list[tuple[int, float]]:
        """``[(g, w), ...]``: the Stribeck column at grid position ``pos`` (a grid index,
        or between two: ``g + f``) as its grid columns' weights. Between grid points the
        column is interpolated linearly in ``log vs``, whose error against the exact
        column at :meth:`vs_at` is at most ``(Δ log vs)²/8 · 1.24`` of ``fs`` (4.1 % on
        the default grid), against up to 19 % for the nearest grid point."""
        g = int(np.floor(pos))
        f = float(pos) - g
        if f <= 1e-12 or g + 1 >= len(self.vs_grid):
            return [(min(g, len(self.vs_grid) - 1), 1.0)]
        return [(g, 1.0 - f), (g + 1, f)]

    def vs_at(self, pos: float) -> float:
        """The Stribeck velocity (rad/s) at grid position ``pos`` (log-interpolated)."""
        w = self.stribeck_weights(pos)
        return float(np.exp(sum(f * np.log(self.vs_grid[g]) for g, f in w)))


def parse_friction_spec(text: str) -> AutoFriction | FrictionModel:
    """``--friction`` text: ``auto`` -> :class:`AutoFriction`, anything else
    :func:`ident.model.friction.parse_friction`."""
    from ident.model.friction import parse_friction

    return AutoFriction() if text.strip().lower() == "auto" else parse_friction(text)


@dataclass(frozen=True)
class JointChoice:
    """One joint's friction terms: ``offset``, ``asymmetric``, and the Stribeck term's
    grid position (:meth:`AutoFriction.stribeck_weights`) or None."""

    offset: bool = False
    asymmetric: bool = False
    stribeck: float | None = None

    @property
    def size(self) -> int:
        return 1 + int(self.offset) + int(self.asymmetric) + int(self.stribeck is not None)

    def terms(self, auto: AutoFriction) -> list[str]:
        out = ["coulomb", "viscous"]
        if self.offset:
            out.append("offset")
        if self.asymmetric:
            out.append("asymmetric")
        if self.stribeck is not None:
            out.append(f"stribeck(vs={auto.vs_at(self.stribeck):.4g})")
        return out


class Superset:
    """The superset columns: rigid base columns (the base without its Coulomb columns),
    then each joint's own candidate friction columns on its own row."""

    def __init__(self, robot: Any, base: Any, auto: AutoFriction) -> None:
        n = int(robot.n)
        indep = list(np.asarray(base.independent))
        fc_full = [N_PARAMS * j + I_FC for j in range(n)]
        if not all(c in indep for c in fc_full):
            from ident.errors import IdentificationError

            raise IdentificationError("--friction auto needs every joint's Coulomb column "
                                      "among the base parameters; give --friction explicitly.")
        self.robot, self.base, self.auto, self.n = robot, base, auto, n
        self.fc_base = np.array([indep.index(c) for c in fc_full])
        self.rigid = np.array([i for i in range(int(base.rank)) if i not in set(self.fc_base)])
        self.wr = int(self.rigid.size)
        self.width = self.wr + auto.own_width

    def blocks(self, prep: Any, chunk: int) -> Any:
        """Yield ``(rows, Phi)``: superset blocks ``(len(rows), n, width)``."""
        from ident.model.regressor import regressor_chunks

        assert prep.candidates is not None
        for rows, y in regressor_chunks(self.robot, prep.q, prep.dq, prep.ddq, chunk=chunk):
            out = np.empty((y.shape[0], self.n, self.width))
            out[..., : self.wr] = y[..., self.base.independent[self.rigid]]
            out[..., self.wr] = 1.0
            out[..., self.wr + 1:] = prep.candidates[rows]
            yield rows, out

    # --- maps from the superset to a model's parameters -------------------------------

    def design_of(self, ki: int, choices: Sequence[JointChoice]) -> tuple[Any, list[np.ndarray],
                                                                       np.ndarray, list[str]]:
        """``(design, maps, T, held)`` of the choices: the union model's
        :class:`ident.model.design.Design`, per joint the superset -> design-column map, the
        design -> free-parameter map ``T`` (terms a joint does not use held at 0, a symmetric
        joint's ``fc_neg`` tied to its ``fc_pos``) and the names of the held terms."""
        from ident.model.design import Design

        a = self.auto
        kind = a.kinds[ki]
        fr = FrictionModel(sign=kind, v0=0.0 if kind == "sign" else a.v0,
                           offset=any(c.offset for c in choices),
                           asymmetric=any(c.asymmetric for c in choices),
                           stribeck=any(c.stribeck is not None for c in choices))
        mid = float(len(a.vs_grid) // 2)
        g_of = [c.stribeck if c.stribeck is not None else mid for c in choices]
        vs = np.array([a.vs_at(g) for g in g_of]) if fr.stribeck else None
        design = Design(self.robot, self.base, fr, vs)
        r, k, ex = int(self.base.rank), design.k, list(fr.extra_linear)
        maps = []
        for j in range(self.n):
            m = np.zeros((self.width, design.width))
            m[np.arange(self.wr), self.rigid] = 1.0
            own = self.wr
            fcb = int(self.fc_base[j])
            if fr.asymmetric:
                m[own + a.col_s(ki), fcb] = m[own + a.col_a(ki), fcb] = 0.5
            else:
                m[own + a.col_s(ki), fcb] = 1.0
            for e, name in enumerate(ex):
                col = r + j * k + e
                if name == "fo":
                    m[own, col] = 1.0
                elif name == "fc_neg":
                    m[own + a.col_s(ki), col], m[own + a.col_a(ki), col] = 0.5, -0.5
                else:  # fs
                    for g, f in a.stribeck_weights(g_of[j]):
                        m[own + a.col_st(g), col] = f
            maps.append(m)
        t = np.eye(design.width)
        held: list[str] = []
        drop: list[int] = []
        names = self.robot.joint_names
        for j, c in enumerate(choices):
            for e, name in enumerate(ex):
                col = r + j * k + e
                if name == "fo" and not c.offset:
                    drop.append(col)
                    held.append(f"{names[j]}.fo")
                elif name == "fs" and c.stribeck is None:
                    drop.append(col)
                    held.append(f"{names[j]}.fs")
                elif name == "fc_neg" and not c.asymmetric:  # fc_neg = fc_pos
                    t[col, :] = 0.0
                    t[col, int(self.fc_base[j])] = 1.0
                    drop.append(col)
                    held.append(f"{names[j]}.fc_neg (= fc_pos)")
        keep = [i for i in range(design.width) if i not in set(drop)]
        return design, maps, t[:, keep], held


@dataclass
class Choice:
    """The outcome of :func:`select`."""

    kind_index: int
    choices: list[JointChoice]
    cv_rms: np.ndarray  # (n,) held-out RMS of the chosen options (N·m)
    kind_scores: dict[str, float]
    options: list[list[tuple[JointChoice, float]]] = field(default_factory=list)
    split: str = ""

    def record(self, auto: AutoFriction, joints: Sequence[str]) -> dict[str, Any]:
        """The result's ``friction_selection`` object."""
        per_joint = []
        for j, name in enumerate(joints):
            ranked = sorted(self.options[j], key=lambda o: o[1])
            chosen = self.choices[j]
            per_joint.append({
                "joint": name,
                "terms": chosen.terms(auto),
                "vs": (auto.vs_at(chosen.stribeck) if chosen.stribeck is not None
                       else None),
                "cv_rms": float(self.cv_rms[j]),
                "runners_up": [{"terms": o.terms(auto), "cv_rms": float(s)}
                               for o, s in ranked if o != chosen][:3],
            })
        return {
            "criterion": (f"held-out torque RMS per joint, {auto.folds}-fold cross-validation "
                          f"({self.split}); the simplest option within one standard "
                          f"error (over the folds) of the best"
                          + (f" or within {100 * auto.min_gain:g} % of it" if auto.min_gain
                             else "")),
            "coulomb_sign": auto.kinds[self.kind_index],
            "coulomb_sign_scores": self.kind_scores,
            "coulomb_sign_score": ("mean over joints of held-out RMS / torque RMS "
                                   "after each joint's choice"),
            "vs_grid": list(auto.vs_grid),
            "joints": per_joint,
        }


def _options(auto: AutoFriction) -> list[JointChoice]:
    out = [JointChoice(o, a, None) for o, a in itertools.product((False, True), repeat=2)]
    return out


class _CV:
    """Held-out RMS per joint of candidate models over the superset folds.

    Each fold's training problem is solved by its normal equations, assembled from
    per-joint Gram blocks: the rigid block summed over joints once per fold, each joint's
    own candidate columns mapped by its small own map (Jacobi-scaled Cholesky with a
    tiny ridge, so an undetermined candidate ranks, and does not fail). Only candidates
    are ranked this way; the chosen model's estimates come from the QR factors.
    """

    RIDGE = 1e-10

    def __init__(self, sup: Superset, folds: Sequence[JointLSQ]) -> None:
        from ident.estimators.crossval import merge

        self.sup = sup
        self.held = list(folds)
        self.trains = [merge([f for i, f in enumerate(folds) if i != k])
                       for k in range(len(folds))]
        self.weigh(np.ones(sup.n))

    def weigh(self, w: np.ndarray) -> None:
        """Per-joint row weights of the training fits (Gautier's ``1/sigma_j``, as WLS)."""
        wr = self.sup.wr
        w2 = np.asarray(w, dtype=float) ** 2
        self.parts = []
        for tr in self.trains:
            g = np.einsum("jai,jak->jik", tr.R, tr.R) * w2[:, None, None]  # (n, W, W)
            h = np.einsum("jai,ja->ji", tr.R, tr.z) * w2[:, None]  # (n, W)
            self.parts.append((g[:, :wr, :wr].sum(axis=0), h[:, :wr].sum(axis=0), g, h))

    def own_map(self, ki: int, c: JointChoice) -> np.ndarray:
        """``(C, k)``: own candidate columns -> the joint's own parameters."""
        a = self.sup.auto
        cols: list[np.ndarray] = []
        e = np.zeros(a.own_width)
        if c.asymmetric:
            pos, neg = e.copy(), e.copy()
            pos[a.col_s(ki)] = pos[a.col_a(ki)] = 0.5
            neg[a.col_s(ki)], neg[a.col_a(ki)] = 0.5, -0.5
            cols += [pos, neg]
        else:
            s = e.copy()
            s[a.col_s(ki)] = 1.0
            cols.append(s)
        if c.offset:
            o = e.copy()
            o[0] = 1.0
            cols.append(o)
        if c.stribeck is not None:
            st = e.copy()
            for g, f in a.stribeck_weights(c.stribeck):
                st[a.col_st(g)] = f
            cols.append(st)
        return np.stack(cols, axis=1)

    def score(self, ki: int, choices: Sequence[JointChoice]) -> np.ndarray:
        """``(n,)`` held-out RMS per joint (N·m)."""
        return self.fold_scores(ki, choices)[0]

    def fold_scores(self, ki: int, choices: Sequence[JointChoice]
                    ) -> tuple[np.ndarray, np.ndarray]:
        """``(rms (n,), fold_mse (k, n))``: held-out RMS per joint and each fold's MSE."""
        wr = self.sup.wr
        n = len(choices)
        maps = [self.own_map(ki, c) for c in choices]
        sizes = [m.shape[1] for m in maps]
        p = wr + sum(sizes)
        starts = np.cumsum([wr, *sizes])
        ss = np.zeros(n)
        cnt = np.zeros(n)
        fold_mse = np.zeros((len(self.held), n))
        for f, ((grr, hr, g, h), he) in enumerate(zip(self.parts, self.held, strict=True)):
            a = np.zeros((p, p))
            b = np.zeros(p)
            a[:wr, :wr], b[:wr] = grr, hr
            for j, m in enumerate(maps):
                s0, s1 = starts[j], starts[j + 1]
                cross = g[j, :wr, wr:] @ m
                a[:wr, s0:s1], a[s0:s1, :wr] = cross, cross.T
                a[s0:s1, s0:s1] = m.T @ g[j, wr:, wr:] @ m
                b[s0:s1] = m.T @ h[j, wr:]
            d = np.sqrt(np.maximum(np.diag(a), 1e-300))
            a_s = a / d[:, None] / d[None, :]
            a_s[np.diag_indices(p)] += self.RIDGE
            try:
                theta = scipy.linalg.cho_solve(scipy.linalg.cho_factor(a_s), b / d) / d
            except np.linalg.LinAlgError:
                theta = np.linalg.lstsq(a_s, b / d, rcond=1e-12)[0] / d
            for j, m in enumerate(maps):
                u = np.concatenate([theta[:wr], m @ theta[starts[j]:starts[j + 1]]])
                r = he.z[j] - he.R[j] @ u
                e = float(r @ r) + float(he.rss0[j])
                ss[j] += e
                cnt[j] += float(he.rows[j])
                fold_mse[f, j] = e / max(float(he.rows[j]), 1.0)
        return np.asarray(np.sqrt(ss / np.maximum(cnt, 1.0))), fold_mse


#: Coordinate sweeps over the joints (a joint's best terms depend on the others' through
#: the shared rigid-body parameters); stops early when a sweep changes nothing.
SWEEPS = 2


def _one_standard_error(tried: dict[JointChoice, tuple[float, np.ndarray]],
                        min_gain: float, floor: float = 0.0) -> JointChoice:
    """The simplest option whose held-out MSE is within one standard error (over folds)
    of the best one's, or whose RMS is within ``min_gain`` (relative) or ``floor`` (N·m)
    of it: a richer model must win by more than the folds scatter (the one-standard-error
    rule) and by more than the data resolve."""
    best = min(tried, key=lambda c: tried[c][0])
    rms_b, mse_b = tried[best]
    k = mse_b.size
    ok = []
    for c, (rms, mse) in tried.items():
        diff = mse - mse_b  # paired over folds
        se = float(np.std(diff, ddof=1) / np.sqrt(k)) if k > 1 else 0.0
        if (float(np.mean(diff)) <= se or rms <= rms_b * (1.0 + min_gain)
                or rms - rms_b <= floor):
            ok.append(c)
    return min(ok, key=lambda c: (c.size, tried[c][0]))


#: Steps (in grid positions) around the chosen Stribeck grid point tried by :func:`_refine_vs`.
VS_STEPS = (-0.75, -0.5, -0.25, 0.25, 0.5, 0.75)


def _refine_vs(pick: JointChoice, trial: Any, auto: AutoFriction) -> JointChoice:
    """``pick`` with its Stribeck velocity moved to the best held-out RMS of the positions
    :data:`VS_STEPS` around it (columns interpolated between grid points, no new pass;
    same terms, so no simplicity rule applies)."""
    assert pick.stribeck is not None
    top = len(auto.vs_grid) - 1
    best, best_rms = pick, trial(pick)
    for d in VS_STEPS:
        pos = pick.stribeck + d
        if 0.0 <= pos <= top:
            c = JointChoice(pick.offset, pick.asymmetric, float(pos))
            r = trial(c)
            if r < best_rms:
                best, best_rms = c, r
    return best


def select(sup: Superset, folds: Sequence[JointLSQ], split: str) -> Choice:
    """Choose the sign and each joint's terms (see the module docstring)."""
    auto = sup.auto
    n = sup.n
    cv = _CV(sup, folds)
    # the training fits weigh each joint's rows by 1/sigma_j (WLS, as the estimators):
    # unweighted, the big joints' noise sets the shared parameters and a small joint's
    # own extra columns win held-out error back that is no friction of its own
    sigma = cv.score(0, [JointChoice() for _ in range(n)])
    cv.weigh(1.0 / np.maximum(sigma, 1e-12 * max(float(sigma.max()), 1e-300)))
    from ident.estimators.crossval import merge

    whole = merge(list(folds))
    tau_rms = np.sqrt((np.sum(whole.z**2, axis=1) + whole.rss0) / np.maximum(whole.rows, 1))
    tau_rms = np.where(tau_rms > 0, tau_rms, 1.0)
    best: Choice | None = None
    scores: dict[str, float] = {}
    wr = sup.wr

    def cols(ki: int) -> np.ndarray:
        return wr + np.arange(auto.col_s(ki), auto.col_s(ki) + auto.per_kind)

    for ki, kind in enumerate(auto.kinds):
        twin = next((kj for kj in range(ki) if all(
            np.allclose(whole.R[j][:, cols(ki)], whole.R[j][:, cols(kj)], rtol=0,
                        atol=1e-10 * max(float(np.abs(whole.R[j]).max()), 1e-300))
            for j in range(n))), None)
        if twin is not None:  # the same columns as an earlier sign (no standstill): its score
            scores[kind] = scores[auto.kinds[twin]]
            continue
        choices = [JointChoice() for _ in range(n)]
        options: list[list[tuple[JointChoice, float]]] = [[] for _ in range(n)]
        for _sweep in range(SWEEPS):
            changed = False
            for j in range(n):
                tried: dict[JointChoice, tuple[float, np.ndarray]] = {}

                def trial(c: JointChoice, j: int = j,
                          tried: dict[JointChoice, tuple[float, np.ndarray]] = tried,
                          ki: int = ki, choices: list[JointChoice] = choices) -> float:
                    if c not in tried:
                        cand = [*choices[:j], c, *choices[j + 1:]]
                        rms, mse = cv.fold_scores(ki, cand)
                        tried[c] = (float(rms[j]), mse[:, j])
                    return tried[c][0]

                for c in _options(auto):
                    trial(c)
                top = min(tried, key=lambda c: tried[c][0])
                for g in range(len(auto.vs_grid)):
                    trial(JointChoice(top.offset, top.asymmetric, float(g)))
                top = min(tried, key=lambda c: tried[c][0])
                if top.stribeck is not None:
                    for c in _options(auto):
                        trial(JointChoice(c.offset, c.asymmetric, top.stribeck))
                pick = _one_standard_error(tried, auto.min_gain,
                                           auto.resolution * float(tau_rms[j]))
                if pick.stribeck is not None:  # vs between the grid's points
                    pick = _refine_vs(pick, trial, auto)
                changed |= pick != choices[j]
                choices[j] = pick
                options[j] = [(c, v[0]) for c, v in tried.items()]
            if not changed:
                break
        cv_now = cv.score(ki, choices)
        score = float(np.mean(cv_now / tau_rms))
        scores[kind] = score
        if best is None or score < scores[auto.kinds[best.kind_index]]:
            best = Choice(ki, choices, cv_now, scores, options, split)
    assert best is not None
    best.kind_scores = scores
    return best


@dataclass
class AutoPass:
    """What the superset pass and the selection give :func:`ident.api.identify_plan`."""

    design: Any
    sessions: list[JointLSQ]  # design columns, all samples, per session
    folds: list[JointLSQ]  # design columns, per fold (fold i of every session merged)
    theta_map: np.ndarray  # design -> free parameters (terms a joint does not use held)
    held: list[str]
    choice: Choice
    split: str


def auto_pass(robot: Any, base: Any, auto: AutoFriction, plans: Sequence[Any], *, chunk: int,
              progress: bool, folds: int = 0) -> AutoPass:
    """One streaming pass over each plan (session) with the superset columns, per fold;
    then the selection and the chosen model's design-column problems (projections)."""
    import sys

    from tqdm import tqdm

    from ident.estimators.crossval import FoldBuilders, merge, trajectory_period_s
    from ident.estimators.lsq_select import project

    sup = Superset(robot, base, auto)
    k = max(2, folds or auto.folds)
    per_session: list[list[JointLSQ]] = []
    split = ""
    for plan in plans:
        rate = float(plan.settings.rate_hz)
        first, last = plan.segments[0], plan.segments[-1]
        t_end = last.t0 + (last.n_grid - 1) / rate
        fb = FoldBuilders(sup.n, sup.width, k, first.t0, t_end - first.t0,
                          trajectory_period_s(plan.session.meta), block_s=auto.block_s)
        split = split or fb.split
        with tqdm(total=plan.samples, desc="regressor (friction auto)", unit="sample",
                  file=sys.stderr, disable=not progress) as bar:
            for block in plan.chunks(candidates=auto.candidates()):
                for rows, phi in sup.blocks(block, chunk):
                    fb.add(phi, block.tau[rows], block.t[rows])
                    bar.update(rows.stop - rows.start)
        per_session.append(fb.build())
    parts = [merge([s[i] for s in per_session]) if len(per_session) > 1 else per_session[0][i]
             for i in range(k)]
    if len(per_session) > 1:
        split += f", fold i of each of the {len(per_session)} sessions together"
    choice = select(sup, parts, split)
    design, maps, t, held = sup.design_of(choice.kind_index, choice.choices)
    return AutoPass(design=design, sessions=[project(merge(s), maps) for s in per_session],
                    folds=[project(f, maps) for f in parts], theta_map=t, held=held,
                    choice=choice, split=split)
