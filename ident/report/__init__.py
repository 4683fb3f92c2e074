"""What an identification run shows a person: the Markdown report, its tables and plots.

- :mod:`~ident.report.markdown`: plain-text tables and the Markdown report;
- :mod:`~ident.report.plots`: PNG figures (matplotlib, imported lazily).
"""
