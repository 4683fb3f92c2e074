"""What a fleet result depends on besides the session's bytes, and the hash of it.

:class:`FleetSettings` (frozen) holds the identification settings of a fleet run
(methods, friction model, preprocessing, GA, robot model, phase, locked joints); its
:meth:`~FleetSettings.record` is a plain JSON object and :meth:`~FleetSettings.digest`
the SHA-256 of that object's canonical JSON (sorted keys, no spaces), so two runs with
equal settings share their results and any change of a setting, or of the URDF's
bytes, makes new ones. The tool version is deliberately not part of it: a new dynid
release does not re-identify a plant's history (use a new fleet folder for that).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["DEFAULT_FRICTION", "DEFAULT_METHODS", "FleetSettings"]

#: a fleet's default: WLS alone (the change detector needs each estimate's standard
#: deviation, which WLS gives; the GA costs tens of times more and gives WLS's)
DEFAULT_METHODS = ("wls",)
#: ``ident run``'s default friction model (``ident.cli.DEFAULT_FRICTION``)
DEFAULT_FRICTION = "threshold"


@dataclass(frozen=True)
class FleetSettings:
    """The settings every session of a fleet run is identified with.

    Attributes:
        methods: estimator keys (``ident.api.ALL_METHODS``).
        friction: the ``--friction`` text (``ident.model.friction.parse_friction``).
        preprocess: an :class:`ident.config.PreprocessSettings` (None: the defaults).
        ga: an :class:`ident.estimators.GASettings` or None.
        robot_urdf: the robot model (None: the default model, ``ident.model.robot.load_robot``).
        phase: use only rows of this ``phase`` (None: all rows).
        locked: ``(joint, position)`` pairs of model joints the sessions do not record.
    """

    methods: tuple[str, ...] = DEFAULT_METHODS
    friction: str = DEFAULT_FRICTION
    preprocess: Any = None
    ga: Any = None
    robot_urdf: str | None = None
    phase: str | None = None
    locked: tuple[tuple[str, float], ...] = field(default_factory=tuple)

    def record(self) -> dict[str, Any]:
        """The settings as a JSON object (what the hash is taken of)."""
        from dataclasses import asdict

        from ident.api import check_methods
        from ident.config import PreprocessSettings
        from ident.model.friction import parse_friction

        prep = self.preprocess or PreprocessSettings()
        urdf: dict[str, Any] | None = None
        if self.robot_urdf is not None:
            p = Path(self.robot_urdf)
            urdf = {"path": str(p), "sha256": hashlib.sha256(p.read_bytes()).hexdigest()}
        return {
            "methods": list(check_methods(self.methods)),
            "friction": parse_friction(self.friction).to_record(),
            "preprocess": prep.to_dict(),
            "ga": None if self.ga is None else asdict(self.ga),
            "robot_urdf": urdf,
            "phase": self.phase,
            "locked": [[j, float(v)] for j, v in self.locked],
        }

    def digest(self) -> str:
        """SHA-256 (hex) of :meth:`record`'s canonical JSON."""
        text = json.dumps(self.record(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode("utf-8")).hexdigest()

    def run_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of :func:`ident.pipeline.identify_session`."""
        from ident.model.friction import parse_friction

        return {
            "robot_urdf": self.robot_urdf,
            "settings": self.preprocess,
            "methods": self.methods,
            "ga": self.ga,
            "friction": parse_friction(self.friction),
            "phase": self.phase,
            "locked": dict(self.locked),
            "progress": False,
        }
