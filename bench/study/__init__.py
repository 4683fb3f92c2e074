"""The paper's Section 4 rerun on the simulated RH06 cell (``bench/paper_study.py``).

The modules, one concern each: :mod:`bench.study.paper` (the paper's Tables 2 and 3 as
printed), :mod:`bench.study.recordings` (the ``daq record --sim`` sessions the study
stands on), :mod:`bench.study.analysis` (identification and validation of one set of
recordings), :mod:`bench.study.stats` (means and spreads over noise draws and GA seeds),
:mod:`bench.study.excitation` (the readings of the paper's excitation frequencies),
:mod:`bench.study.report` and :mod:`bench.study.figures` (what ``docs/study/`` holds).
"""
