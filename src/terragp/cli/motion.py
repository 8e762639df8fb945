"""``terragp motion``: terrain-aware position prediction (seed 001).

Subcommands, each a shell over one library function:

* ``reproduce [--quick] [--seed N] [--out DIR] [--force]``: the simulated experiment
  (:func:`terragp.evaluation.motion_experiment.reproduce_motion`).
* ``evaluate-borealtc DIR [--out OUT] [--force]``: terrain classification on BorealTC.
* ``evaluate-drive DIR [--out OUT] [--force]``: velocity models and trajectories on DRIVE.
* ``simulate --out FILE.npz [--seed N] [--force]``: write the simulated test drive.
"""

from __future__ import annotations

import argparse
import json
import sys

__all__ = ["register"]


def _print_summary(metrics: dict, out: str) -> None:
    # one line per top-level key: readable without scrolling through confusion matrices
    for k, v in metrics.items():
        print(f"{k}: {json.dumps(v)}")
    print(f"report: {out}/report.md", file=sys.stderr)


def _reproduce(args: argparse.Namespace) -> int:
    from terragp.evaluation.motion_experiment import reproduce_motion

    out = args.out or ("motion_quick" if args.quick else "motion_reproduce")
    m = reproduce_motion(out, quick=args.quick, seed=args.seed, force=args.force)
    _print_summary(m, out)
    return 0


def _borealtc(args: argparse.Namespace) -> int:
    from terragp.evaluation.motion_experiment import evaluate_borealtc

    out = args.out or "motion_borealtc"
    m = evaluate_borealtc(args.data_dir, out, force=args.force, seed=args.seed, quick=args.quick)
    _print_summary(m, out)
    return 0


def _drive(args: argparse.Namespace) -> int:
    from terragp.evaluation.motion_experiment import evaluate_drive

    out = args.out or "motion_drive"
    m = evaluate_drive(args.data_dir, out, force=args.force, seed=args.seed, quick=args.quick)
    _print_summary(m, out)
    return 0


def _simulate(args: argparse.Namespace) -> int:
    from terragp.sim.drives import simulate_to_file

    p = simulate_to_file(args.out, seed=args.seed, n_positions=args.positions, force=args.force)
    print(f"wrote {p}", file=sys.stderr)
    return 0


def register(subparsers) -> None:
    """Add ``motion`` and its subcommands to the top-level parser."""
    p = subparsers.add_parser("motion", help="terrain-aware position prediction (seed 001)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="motion_command", metavar="SUBCOMMAND")
    p.set_defaults(func=lambda a: (p.print_help(), 2)[1])

    r = sub.add_parser("reproduce", help="the simulated seed-001 experiment (report.md, metrics.json)")
    r.add_argument("--quick", action="store_true", help="small problem, about a minute")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--out", default=None, help="output folder (default motion_reproduce/ or motion_quick/)")
    r.add_argument("--force", action="store_true", help="overwrite an existing report")
    r.set_defaults(func=_reproduce)

    b = sub.add_parser("evaluate-borealtc", help="terrain classification on the BorealTC data set")
    b.add_argument("data_dir", help="BorealTC folder (holding ASPHALT/, SNOW/, ...)")
    b.add_argument("--out", default=None)
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--quick", action="store_true", help="fewer training windows")
    b.add_argument("--force", action="store_true")
    b.set_defaults(func=_borealtc)

    d = sub.add_parser("evaluate-drive", help="velocity models and trajectories on the DRIVE data")
    d.add_argument("data_dir", help="DRIVE folder (holding runs/ and steady_state_all_terrain.csv.gz)")
    d.add_argument("--out", default=None)
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--quick", action="store_true", help="fewer training cases")
    d.add_argument("--force", action="store_true")
    d.set_defaults(func=_drive)

    s = sub.add_parser("simulate", help="write the simulated test drive to an .npz file")
    s.add_argument("--out", required=True, help="FILE.npz")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--positions", type=int, default=190, help="command steps (190 in the paper)")
    s.add_argument("--force", action="store_true")
    s.set_defaults(func=_simulate)
