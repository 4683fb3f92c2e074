"""Dynamic parameter identification (``ident``).

Kept import-light on purpose: ``ident.errors`` is the root of the project's
exception tree and is imported by ``drivers`` and ``daq`` too, so importing
this package must not pull in pinocchio, pandas or matplotlib.
"""

#: The one version of the dynid distribution (pyproject.toml reads it from here).
__version__ = "0.1.0"
