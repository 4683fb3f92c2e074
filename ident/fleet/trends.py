"""Each robot's history of base parameters, which joint each term belongs to, its alarms.

:func:`terms_of` reads a base parameter's name (``joint2.fc``, ``joint5.mz -
0.1*joint6.m + joint6.mz``) into a :class:`Term`: the joints whose parameters it
combines (the first of them owns it), and whether it is a friction term (every
parameter in it a friction parameter) or an inertia term. :func:`analyse` groups the
fleet table by robot (one method, sessions in time order), runs
:func:`ident.fleet.detect.detect` on every base parameter and returns one
:class:`RobotTrend` per robot with its :class:`Finding` s (the alarms with their
evidence).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ident.fleet.detect import Alarm, DetectorSettings, detect
from ident.fleet.table import FRICTION_TERMS

__all__ = ["Finding", "RobotTrend", "Term", "analyse", "terms_of"]

_TOKEN = re.compile(r"([A-Za-z_][\w-]*)\.([A-Za-z_]\w*)")


@dataclass(frozen=True)
class Term:
    """A base parameter: its position, name, joints (owner first), its ``(joint, param)``
    parts and kind."""

    index: int
    name: str
    joints: tuple[str, ...]
    parts: tuple[tuple[str, str], ...]
    kind: str  # "friction" or "inertia"

    @property
    def owner(self) -> str:
        return self.joints[0] if self.joints else "?"

    def has(self, joint: str, param: str) -> bool:
        """Whether the term contains ``joint``'s parameter ``param``."""
        return (joint, param) in self.parts


def terms_of(names: Sequence[str], joints: Sequence[str]) -> list[Term]:
    """:class:`Term` s of base parameter ``names`` for a robot with ``joints``."""
    out = []
    known = set(joints)
    for i, name in enumerate(names):
        tokens = [(j, p) for j, p in _TOKEN.findall(name) if j in known]
        owners: list[str] = []
        for j, _ in tokens:
            if j not in owners:
                owners.append(j)
        friction = bool(tokens) and all(p in FRICTION_TERMS for _, p in tokens)
        out.append(Term(i, name, tuple(owners), tuple(tokens),
                        "friction" if friction else "inertia"))
    return out


@dataclass(frozen=True)
class Finding:
    """An alarm with the robot's context: when, which term, how far from the baseline."""

    robot_id: str
    term: Term
    alarm: Alarm
    onset_time: Any
    alarm_time: Any
    onset_session: str
    value: float
    std: float

    @property
    def change_pct(self) -> float:
        mu = self.alarm.baseline_mean
        return 100.0 * (self.value - mu) / abs(mu) if mu else float("nan")


@dataclass
class RobotTrend:
    """One robot's history (``m`` sessions, ``p`` base parameters) and its findings."""

    robot_id: str
    method: str
    joints: tuple[str, ...]
    terms: list[Term]
    times: Any  # pandas DatetimeIndex (m,)
    sessions: list[str]
    x: np.ndarray  # (m, p)
    s: np.ndarray  # (m, p)
    settings: DetectorSettings
    evidence: dict[str, Any] = field(default_factory=dict)
    findings: list[Finding] = field(default_factory=list)
    note: str | None = None

    @property
    def suspects(self) -> tuple[str, ...]:
        """The joints whose parameters explain the alarms: those every alarmed term
        contains (a changed tool shows in every term holding the last link's mass), else
        the joints owning an alarmed term."""
        if not self.findings:
            return ()
        common = set(self.findings[0].term.joints)
        for f in self.findings[1:]:
            common &= set(f.term.joints)
        chosen = common or {f.term.owner for f in self.findings}
        return tuple(j for j in self.joints if j in chosen)

    @property
    def strongest(self) -> Finding | None:
        """The finding furthest from the baseline (largest ``|z|``); its onset is the
        robot's change day (a weak term's onset is the least certain)."""
        return max(self.findings, key=lambda f: abs(f.alarm.z), default=None)

    @property
    def enough(self) -> bool:
        """Whether there are sessions beyond the baseline to judge."""
        return self.x.shape[0] > self.settings.baseline


def _joints_of(frame: Any) -> tuple[str, ...]:
    return tuple(c[len("train_rms."):] for c in frame.columns if c.startswith("train_rms."))


def analyse(frame: Any, settings: DetectorSettings, method: str | None = None
            ) -> tuple[str, list[RobotTrend]]:
    """``(method, trends)``: one :class:`RobotTrend` per robot of the fleet ``frame``
    (:func:`ident.fleet.table.table_of`) for ``method`` (default: ``wls`` if present,
    else the first method in the table)."""
    methods = list(dict.fromkeys(frame["method"])) if len(frame) else []
    if method is None:
        method = "wls" if "wls" in methods else (methods[0] if methods else "wls")
    rows = frame[frame["method"] == method]
    trends: list[RobotTrend] = []
    for robot_id, group in rows.groupby("robot_id", sort=True):
        group = group.sort_values(["time", "key"], kind="stable")
        names = list(group.iloc[-1]["base_names"])
        same = group["base_names"].map(lambda v, names=names: list(v) == names)
        note = None
        if not same.all():
            note = (f"{int((~same).sum())} session(s) with other base parameters (another "
                    "model or friction setting) left out")
            group = group[same]
        joints = tuple(j for j in _joints_of(group) if group[f"train_rms.{j}"].notna().any())
        x = np.array([list(v) for v in group["base"]], dtype=float)
        s = np.array([list(v) for v in group["base_std"]], dtype=float)
        trend = RobotTrend(str(robot_id), method, joints, terms_of(names, joints),
                           group["time"].reset_index(drop=True), list(group["session"]),
                           x, s, settings, note=note)
        if trend.enough:
            alarms, trend.evidence = detect(x, s, settings)
            for a in alarms:
                trend.findings.append(Finding(
                    trend.robot_id, trend.terms[a.term], a, trend.times[a.onset],
                    trend.times[a.index], trend.sessions[a.onset], float(x[a.index, a.term]),
                    float(s[a.index, a.term])))
            trend.findings.sort(key=lambda f: (f.alarm.onset, f.term.index))
        elif trend.note is None:
            trend.note = (f"{x.shape[0]} session(s): not more than the baseline of "
                          f"{settings.baseline}, nothing to judge yet")
        trends.append(trend)
    return method, trends
