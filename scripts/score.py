"""Score a written run in the user's coordinates: python scripts/score.py RUN_DIR POINTS [--clean CLEAN]

    python scripts/score.py outputs/train/2026-12-18_10-00-00 scans/rod.txt --clean scans/rod_clean.txt

Prints e (the mean distance from each point of POINTS to the curve the run wrote) and, with --clean, truth
(the same from the clean curve), as JSON (rodnet.score, docs/physics.md §5.5). A run in space (its
deformed_curve.csv has a z column) is scored in 3D, from points files of three columns (x y z). Exit 1 on an
unreadable input.
"""

from __future__ import annotations

import argparse
import json
import sys

from rodnet.score import score_run


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", help="a run directory written by train.py (it holds deformed_curve.csv)")
    ap.add_argument("points", help="the measured points file (x y or x y z columns, or a CSV naming x, y and z)")
    ap.add_argument("--clean", help="a file of clean points, when the truth is known")
    ap.add_argument("--scale", type=float, default=1.0, help="the run's target.scale (default 1)")
    args = ap.parse_args(argv)
    try:
        print(json.dumps(score_run(args.run_dir, args.points, args.clean, scale=args.scale), indent=2))
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
