"""``terragp motion``: terrain-aware motion prediction (Brunner et al.).

Subcommands, each a shell over one library function:

* ``reproduce``: the simulated experiment
  (:func:`terragp.evaluation.motion_reproduce.reproduce_motion`).
* ``evaluate-borealtc DIR``: terrain classification on BorealTC
  (:func:`terragp.evaluation.borealtc_protocol.evaluate_borealtc`).
* ``evaluate-drive DIR``: velocity models and trajectories on DRIVE
  (:func:`terragp.evaluation.drive_protocol.evaluate_drive`).
* ``simulate --out FILE.npz``: the simulated test drive
  (:func:`terragp.sim.drives.simulate_to_file`); ``simulate --bag OUT_DIR``: the training drives
  and the test drive as bags (:func:`terragp.sim.drive_bags.simulate_drive_bags`), printing the
  ``motion train`` and ``motion predict`` command lines for them.
* ``train --bag BAG:TERRAIN ...``: per-terrain velocity models and the terrain classifier
  (:func:`terragp.motion.training.train_motion_from_bags`).
* ``predict --bag BAG --model MODEL --out DIR``: the open-loop trajectory with its uncertainty
  as PNG, CSV and a ``nav_msgs/Path`` bag
  (:func:`terragp.motion.prediction.predict_motion_from_bag`, drawn by
  :func:`terragp.evaluation.motion_plots.plot_prediction` and scored by
  :func:`terragp.evaluation.motion_protocol.score_prediction`).

``--seed N`` is the library's ``random_state=N``. Each prints a short summary, or the whole
result as JSON with ``--json``.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from collections.abc import Mapping
from typing import Any

from terragp.cli._args import (
    add_output_arguments,
    add_seed_argument,
    emit,
    int_in,
    label,
    to_json,
)
from terragp.cli.config import (
    DRIVE_FLAGS,
    add_bag_config_arguments,
    config_from_args,
    config_keys_given,
)

__all__ = ["register"]

_PAPER = "terrain-aware motion prediction (Brunner et al.)"
_DESCRIPTION = f"""{_PAPER[0].upper()}{_PAPER[1:]}: per-terrain GP velocity models, a UKF
that carries their uncertainty into the position, and terrain classified from IMU vibration
with a 2-step Bayes filter.

Run the simulated experiment with `reproduce`, or work on drive bags: `simulate --bag` writes
example bags, `train` fits a model file from labelled drive bags and `predict` draws a drive's
open-loop trajectory."""
#: --cases: command steps per simulated training drive (the paper: 1500)
CASES = (10, 20_000)
#: --positions: command steps of the simulated test drive (3 per terrain at least; 190 in the
#: paper, 63 s at 3 Hz)
POSITIONS = (9, 20_000)
_MODELS = ("dynamic_gp", "dynamic_svm_knn", "averaged", "static_gp")


def _model_lines(m: Mapping[str, Any]) -> list[tuple[str, str]]:
    """``model: SMSE v, SMSE omega, MSDE_10`` lines of the models a metrics dict holds."""
    lines = []
    for k in _MODELS:
        row = m.get(k)
        if not isinstance(row, Mapping):
            continue
        keys: tuple[tuple[str, str], ...] = (
            ("smse_v", "SMSE v"), ("smse_omega", "SMSE omega"), ("msde_10", "MSDE_10 (m)"))
        if not any(k in row for k, _ in keys):
            keys = (("mse_v", "MSE v"), ("mse_omega", "MSE omega"))
        parts = [f"{name} {row[key]:.3f}" for key, name in keys
                 if isinstance(row.get(key), (int, float))]
        lines.append((k, ", ".join(parts) if parts else "-"))
    cls = m.get("classification")
    if isinstance(cls, Mapping) and isinstance(cls.get("accuracy"), (int, float)):
        lines.append(("terrain classification accuracy", f"{cls['accuracy']:.3f}"))
    return lines


def _reproduce(args: argparse.Namespace) -> int:
    from terragp.evaluation.motion_reproduce import reproduce_motion

    out = args.out or ("motion_quick" if args.quick else "motion_reproduce")
    m = reproduce_motion(out, quick=args.quick, random_state=args.seed, force=args.force)
    emit(args, m, f"{_PAPER}: report {out}/report.md", _model_lines(m))
    return 0


def _borealtc(args: argparse.Namespace) -> int:
    from terragp.evaluation.borealtc_protocol import METHODS, evaluate_borealtc

    out = args.out or "motion_borealtc"
    repeats = args.repeats if args.repeats is not None else (2 if args.quick else 5)
    m = evaluate_borealtc(args.data_dir, out, force=args.force, random_state=args.seed,
                          quick=args.quick, n_repeats=repeats, features=args.features,
                          protocol=args.protocol)
    bal, sd = m["balanced_accuracy"], m["balanced_accuracy_sd"]
    lines = [(f"{k} balanced accuracy", f"{bal[k]:.3f} +- {sd[k]:.3f} (ECE {m['ece'][k]:.3f})")
             for k in METHODS if k in bal]
    emit(args, m, f"terrain classification on BorealTC ({m['n_repeats']} repeat(s), "
         f"{m['window_samples']}-sample windows = {m['window_s']:.3g} s): report "
         f"{out}/report.md", lines)
    return 0


def _drive(args: argparse.Namespace) -> int:
    from terragp.evaluation.drive_protocol import evaluate_drive

    out = args.out or "motion_drive"
    m = evaluate_drive(args.data_dir, out, force=args.force, random_state=args.seed,
                       quick=args.quick, repeats=args.repeats, test_dir=args.test,
                       kernel=args.kernel, n_inducing=args.n_inducing)
    lines = []
    for k, v in m.items():
        if isinstance(v, Mapping) and isinstance(v.get("msde_10"), float):
            lines.append((k, f"MSDE_10 {v['msde_10']:.3f} +- {v.get('msde_10_sd') or 0:.3f} m"))
    emit(args, m, f"velocity models on DRIVE ({m['n_repeats']} training seeds): report "
         f"{out}/report.md", lines or None)
    return 0


def _flavour(value: str | None) -> str:
    """``--flavour``, checked before anything is read or written."""
    from terragp.errors import InputError
    from terragp.io import FLAVOURS

    flavour = "mcap" if value is None else value
    if flavour not in FLAVOURS:
        raise InputError(f"--flavour {flavour!r} is not a bag flavour; use one of "
                         f"{', '.join(FLAVOURS)}")
    return flavour


def _simulate(args: argparse.Namespace) -> int:
    from terragp.errors import InputError

    if (args.out is None) == (args.bag is None):
        raise InputError("motion simulate: give either --out FILE.npz (the test drive as an "
                         ".npz) or --bag OUT_DIR (training and test drives as bags), not "
                         f"{'both' if args.out else 'neither'}")
    if args.out is not None:
        if args.flavour is not None or args.cases is not None or config_keys_given(args):
            raise InputError("--flavour, --cases and the bag configuration flags are for "
                             "--bag OUT_DIR; --out writes an .npz")
        from terragp.sim.drives import simulate_to_file

        p = simulate_to_file(args.out, random_state=args.seed, n_positions=args.positions,
                             force=args.force)
        emit(args, {"path": str(p), "n_positions": args.positions},
             f"wrote the test drive {p}", [("positions", args.positions)])
        return 0
    from terragp.sim.drive_bags import simulate_drive_bags

    flavour = _flavour(args.flavour)
    sim = simulate_drive_bags(args.bag, random_state=args.seed, flavour=flavour, force=args.force,
                              config=config_from_args(args),
                              n_cases=300 if args.cases is None else args.cases,
                              n_test_positions=args.positions)
    train = ["terragp", "motion", "train"]
    for arg in sim["bag_args"]:
        train += ["--bag", arg]
    train_line = shlex.join([*train, "--out", "motion.npz"])
    predict = ["terragp", "motion", "predict", "--bag", sim["test"], "--model", "motion.npz",
               "--out", "prediction"]
    predict_line = shlex.join(predict + (["--flavour", flavour] if flavour != "mcap" else []))
    if args.json:
        print(to_json({**sim, "train_command": train_line, "predict_command": predict_line}))
        return 0
    written = [f"{p} ({t})" for t, p in sim["train"].items()] + [f"{sim['test']} (test drive)"]
    print(f"wrote {', '.join(written)}; next:", file=sys.stderr)
    print(train_line)
    print(predict_line)
    return 0


def _train(args: argparse.Namespace) -> int:
    from terragp.motion.training import parse_bag_terrain, train_motion_from_bags

    pairs = [parse_bag_terrain(s) for s in args.bag]
    result = train_motion_from_bags(pairs, args.out, config=config_from_args(args),
                                    random_state=args.seed, force=args.force,
                                    n_inducing=args.n_inducing,
                                    cov_inducing=args.cov_inducing)
    emit(args, result, f"wrote the motion model {result['model']}",
         [(label(k), v) for k, v in result.items()
          if k not in ("model", "bags", "training_data_sha256")])
    return 0


def _predict(args: argparse.Namespace) -> int:
    from terragp.evaluation.motion_plots import plot_prediction
    from terragp.evaluation.motion_protocol import score_prediction
    from terragp.motion.prediction import predict_motion_from_bag

    result = predict_motion_from_bag(args.bag, args.model, args.out,
                                     config=config_from_args(args), force=args.force,
                                     initial_terrain=args.initial_terrain,
                                     flavour=_flavour(args.flavour), draw=plot_prediction,
                                     score=score_prediction)
    emit(args, result, f"wrote the predicted trajectory to {args.out}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``motion`` and its subcommands to the top-level parser."""
    p = subparsers.add_parser("motion", help=_PAPER, description=_DESCRIPTION)
    sub = p.add_subparsers(dest="subcommand", metavar="SUBCOMMAND")
    p.set_defaults(func=lambda a: (p.print_help(), 2)[1])

    r = sub.add_parser("reproduce",
                       help="the simulated experiment (report.md, metrics.json, figures)",
                       description=f"Reproduce {_PAPER} on simulated drives.")
    r.add_argument("--quick", action="store_true",
                   help="small problem (seconds; the full run takes tens of seconds)")
    add_seed_argument(r, "the simulated drives and the fits")
    r.add_argument("--out", default=None,
                   help="output folder (default: motion_reproduce/, or motion_quick/ with "
                   "--quick)")
    r.add_argument("--force", action="store_true", help="overwrite an existing report")
    add_output_arguments(r)
    r.set_defaults(func=_reproduce)

    b = sub.add_parser("evaluate-borealtc", help="terrain classification on the BorealTC data set")
    b.add_argument("data_dir", help="BorealTC folder (one folder per class, e.g. ASPHALT/, "
                   "SNOW/, with imu_XX.csv and pro_XX.csv; any IMU rate)")
    b.add_argument("--out", default=None,
                   help="output folder for report.md and metrics.json (default: motion_borealtc)")
    add_seed_argument(b, "the splits and the fits (repeat r uses seed N + r)")
    b.add_argument("--repeats", type=int_in(1, 50), default=None, metavar="N",
                   help="splits to average over, 1 to 50 (default 5, or 2 "
                   "with --quick; under --protocol borealtc the folds, at most 5)")
    b.add_argument("--features", choices=("seed", "imu6"), default="seed",
                   help="seed: 64 FFT magnitudes of the vertical acceleration (the paper's "
                   "eq. 11); imu6: spectra of all six IMU axes plus motor currents and wheel "
                   "speeds (default seed)")
    b.add_argument("--protocol", choices=("run", "borealtc"), default="run",
                   help="run: hold out whole runs (default); borealtc: the BorealTC paper's "
                   "5 s partitions in 5 stratified folds with 1.7 s windows (flatters: one run "
                   "on both sides)")
    b.add_argument("--quick", action="store_true",
                   help="400 training windows and 2 repeats unless --repeats is given")
    b.add_argument("--force", action="store_true", help="overwrite an existing report in --out")
    add_output_arguments(b)
    b.set_defaults(func=_borealtc)

    d = sub.add_parser("evaluate-drive", help="velocity models and trajectories on the DRIVE data")
    d.add_argument("data_dir",
                   help="DRIVE folder (holding runs/ and, optionally, "
                   "steady_state_all_terrain.csv.gz)")
    d.add_argument("--test", default=None, metavar="TEST_DIR",
                   help="score the runs of TEST_DIR/runs with models trained on all runs of "
                   "DATA_DIR (default: run-grouped held-out runs of DATA_DIR)")
    d.add_argument("--repeats", type=int_in(1, 100), default=5, metavar="N",
                   help="training seeds; every figure is the mean and sd over them (default 5)")
    d.add_argument("--kernel", choices=("linear", "se"), default="linear",
                   help="covariance of every GP velocity model: linear (Bayesian linear "
                   "regression, default) or se (seed 001's squared exponential)")
    d.add_argument("--n-inducing", type=int_in(1, 20_000), default=None, metavar="M",
                   help="sparse GP velocity models with M inducing inputs (VFE; default: "
                   "exact GPs)")
    d.add_argument("--out", default=None,
                   help="output folder for report.md and metrics.json (default: motion_drive)")
    add_seed_argument(d, "the subsamples and the fits")
    d.add_argument("--quick", action="store_true", help="fewer training cases")
    d.add_argument("--force", action="store_true", help="overwrite an existing report in --out")
    add_output_arguments(d)
    d.set_defaults(func=_drive)

    s = sub.add_parser(
        "simulate", help="simulated drives: the test drive as .npz, or all drives as bags",
        usage="%(prog)s (--out FILE.npz | --bag OUT_DIR [--flavour {mcap,sqlite3,ros1}] "
              "[--cases N] [--config FILE] [--cmd-topic ...]) [--seed N] [--positions N] "
              "[--force] [--json]",
        description="Write the simulated test drive to an .npz file (--out), or the training "
        "drives (one per terrain: OUT_DIR/train_field, train_grass, train_asphalt) and the "
        "test drive (OUT_DIR/test) as bags (--bag) with commands, a 100 Hz IMU and the "
        "odometry, and print the `motion train` and `motion predict` lines for them.")
    s.add_argument("--out", default=None, metavar="FILE.npz", help="the test drive as .npz")
    s.add_argument("--bag", default=None, metavar="OUT_DIR",
                   help="folder for the drive bags (ROS 1: .bag files)")
    s.add_argument("--flavour", default=None, metavar="{mcap,sqlite3,ros1}",
                   help="bag flavour with --bag (default mcap)")
    s.add_argument("--cases", type=int_in(*CASES), default=None, metavar="N",
                   help=f"command steps per training drive with --bag, {CASES[0]} to "
                   f"{CASES[1]} (default 300; the paper 1500)")
    add_seed_argument(s, "the simulated drives")
    s.add_argument("--positions", type=int_in(*POSITIONS), default=190, metavar="N",
                   help=f"command steps of the test drive, {POSITIONS[0]} to {POSITIONS[1]} "
                   "(the paper: 190, 63 s at 3 Hz)")
    s.add_argument("--force", action="store_true", help="replace existing outputs")
    add_output_arguments(s)
    add_bag_config_arguments(s, DRIVE_FLAGS)
    s.set_defaults(func=_simulate)

    t = sub.add_parser(
        "train", help="velocity models and terrain classifier from labelled drive bags",
        description="Fit, per terrain, GP velocity models (v, omega) and the multi-class GP "
        "terrain classifier on the drives' IMU vibration; one drive bag per --bag "
        "BAG:TERRAIN (several may share a terrain; at least two terrains). Each bag needs "
        "commands, IMU and odometry. Writes one model file (kind 'motion', no pickle).")
    t.add_argument("--bag", action="append", required=True, metavar="BAG:TERRAIN",
                   help="a drive bag and its terrain, e.g. runs/grass1.bag:grass (repeat)")
    t.add_argument("--out", required=True, metavar="MODEL", help="model file to write (.npz)")
    t.add_argument("--n-inducing", type=int_in(1, 20_000), default=None, metavar="M",
                   help="sparse GP velocity models with M inducing inputs (VFE; a streaming "
                   "step costs O(M) per GP instead of O(cases); default: exact GPs)")
    t.add_argument("--cov-inducing", type=int_in(1, 20_000), default=None, metavar="m",
                   help="the terrain classifier's fast predictor: the exact posterior and mean, "
                   "its predictive covariance projected on m inducing windows, Gauss-Hermite "
                   "probabilities (at most the training windows; saved in the model file; "
                   "default: the exact predictor)")
    add_seed_argument(t, "the subsamples and the fits")
    t.add_argument("--force", action="store_true", help="overwrite MODEL")
    add_output_arguments(t)
    add_bag_config_arguments(t, DRIVE_FLAGS)
    t.set_defaults(func=_train)

    q = sub.add_parser(
        "predict", help="open-loop trajectory of a drive bag with its uncertainty",
        description="Replay the bag's commands and IMU through the terrain classifier, the "
        "Bayes filter, the terrain's GP velocity model and the UKF, open loop from a standstill "
        "(odometry, if the bag has it, gives the start pose and the comparison). Writes "
        "DIR/prediction.png, DIR/prediction.csv and the nav_msgs/Path bag DIR/prediction "
        "(prediction.bag for ROS 1).")
    q.add_argument("--bag", required=True, metavar="BAG", help="a drive bag (commands, IMU)")
    q.add_argument("--model", required=True, metavar="MODEL",
                   help="a model file of `motion train`")
    q.add_argument("--out", required=True, metavar="DIR", help="output folder")
    q.add_argument("--initial-terrain", default=None, metavar="TERRAIN",
                   help="model applied before the first classification (default: the "
                        "mixture of all terrain models weighted by the classifier's prior)")
    q.add_argument("--flavour", default=None, metavar="{mcap,sqlite3,ros1}",
                   help="flavour of the output path bag (default mcap)")
    q.add_argument("--force", action="store_true", help="overwrite a prediction in DIR")
    add_output_arguments(q)
    add_bag_config_arguments(q, DRIVE_FLAGS)
    q.set_defaults(func=_predict)
