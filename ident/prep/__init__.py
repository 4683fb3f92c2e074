"""From a session's samples to the identification's rows: filtering, resampling, derivatives.

- :mod:`~ident.prep.preprocess`: the preprocessing of a session, streamed;
- :mod:`~ident.prep.cutoff`: the settings it derives (period, cutoff, trim);
- :mod:`~ident.prep.filters`: its signal stages as free array functions;
- :mod:`~ident.prep.friction_columns`: the Coulomb / Stribeck columns built on the grid.
"""
