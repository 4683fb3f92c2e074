"""``ident fleet``: identify a plant's sessions on Dask and watch each joint's parameters drift.

Modules by concern: :mod:`~ident.fleet.settings` (what a result depends on, and its
hash), :mod:`~ident.fleet.keys` (session discovery and result keys),
:mod:`~ident.fleet.store` (the fleet folder: results written once, atomically),
:mod:`~ident.fleet.task` (one session's identification, run on a worker),
:mod:`~ident.fleet.runners` (where tasks run: serially here, or on a Dask cluster),
:mod:`~ident.fleet.run` (``ident fleet run``), :mod:`~ident.fleet.table` (the Parquet
table of key figures), :mod:`~ident.fleet.detect` (the change detector),
:mod:`~ident.fleet.report` and :mod:`~ident.fleet.plots` (``ident fleet report``),
:mod:`~ident.fleet.cli` (the subcommands).

Importing this package imports nothing heavy: Dask is imported only by
:mod:`~ident.fleet.runners` when a cluster is opened, numpy and pandas only by the
modules that compute.
"""
