"""The paper's experiment end to end on the simulated RH06 cell, beside its Tables 2 and 3.

Run: ``.venv/bin/python bench/paper_study.py`` (rebuilds ``docs/study/``; ``--help``).

Records, per preset and per noise draw, the training session (fifth-order Fourier) and
the three validation sessions (second Fourier, straight line, circular arc) with
``daq record --sim`` (``bench.study.recordings``), identifies with OLS, WLS, WLS-GA (the
paper's GA settings, one run per GA seed), pc-wls and pc-wls-GA, validates, and writes
``docs/study/``: README.md (findings), Tables 2 and 3 analogues beside the paper's, base
parameters against the simulator's truth, the Figure 2 analogue, the excitation readings,
run times and ``study.json`` (every number). Deterministic for a given ``--seed`` as far
as the recordings are (a SYNC slot the loaded machine skips changes a session; the
number skipped is reported); run times are not, they go to ``timing.md`` only.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from bench.study import recordings  # noqa: E402
from bench.study.study import StudyConfig, run_study  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "study",
                   help="output folder (docs/study)")
    p.add_argument("--work", type=Path, default=Path("/tmp/dynid-paper-study"),
                   help="folder for the recorded sessions (/tmp/dynid-paper-study)")
    p.add_argument("--seed", type=int, default=0, help="study seed: noise and GA seeds (0)")
    p.add_argument("--presets", default="auto",
                   help="comma-separated simulator presets; auto: ideal,realistic where "
                   "daq record has --sim-preset, else today's simulator")
    p.add_argument("--replicates", type=int, default=5, help="noise draws per preset (5)")
    p.add_argument("--ga-seeds", type=int, default=10, help="GA seeds per draw (10)")
    p.add_argument("--generations", type=int, default=120, help="GA generations (120)")
    p.add_argument("--jobs", type=int, default=2, help="recordings at once (2)")
    p.add_argument("--short", action="store_true",
                   help="short sessions (bench/study_traj/short_*), for tests")
    p.add_argument("--no-excitation", action="store_true",
                   help="skip the excitation readings")
    p.add_argument("--reuse", action="store_true",
                   help="keep sessions already in --work (same seed and settings)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    if args.presets == "auto":
        presets = (("ideal", "realistic") if recordings.preset_supported()
                   else (recordings.TODAY,))
    else:
        presets = tuple(x for x in args.presets.split(",") if x)
    cfg = StudyConfig(out=args.out, work=args.work, seed=args.seed, presets=presets,
                      replicates=args.replicates, ga_seeds=args.ga_seeds,
                      generations=args.generations, jobs=args.jobs, short=args.short,
                      excitation=not args.no_excitation, reuse=args.reuse)
    t0 = time.perf_counter()
    summary = run_study(cfg).summary
    wall = time.perf_counter() - t0
    for preset in summary["presets"]:
        f = summary[preset]
        for m in ("ols", "wls-ga", "pc-wls", "pc-wls-ga"):
            if isinstance(f.get(m), dict):
                print(f"{preset:10s} {m:10s} improvement over WLS: mean {f[m]['mean']:+.2f} %, "
                      f"cells better/worse beyond spread {f[m]['better_cells']}/"
                      f"{f[m]['worse_cells']} of {f[m]['cells']}")
    print(json.dumps({"wall_s": round(wall, 1), "record_s": summary["record_s"],
                      "analyse_s": summary["analyse_s"]}))
    print(f"wrote {args.out} in {wall / 60:.1f} min")
    return 0


if __name__ == "__main__":
    sys.exit(main())
