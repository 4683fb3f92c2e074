"""The fleet's own errors, in dynid's exception tree.

:class:`ClusterError` (runtime, exit 1): the Dask scheduler cannot be reached or the
cluster cannot be started. :class:`FleetInputError` (bad input, exit 2): no session
matches, the fleet folder is not one, another run holds it.
"""

from __future__ import annotations

from ident.errors import DynidError, InputError

__all__ = ["ClusterError", "FleetBusy", "FleetInputError"]


class ClusterError(DynidError):
    """The Dask cluster could not be reached or started."""


class FleetInputError(InputError):
    """A fleet command's input is not usable (one sentence)."""


class FleetBusy(DynidError):
    """Another ``ident fleet run`` holds the fleet folder."""
