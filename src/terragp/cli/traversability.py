"""``terragp traversability``: traversability from demonstration (Berczi et al. 2015), whole or
stage by stage.

``reproduce`` runs everything on a simulated demonstration; the stages run on a user's own log
or bag: ``simulate`` (a log ``.npz``, or with ``--bag`` a ROS bag), ``patches`` (the labelled
patch set), ``train`` (a model file, from a patch set or with ``--bag`` from a bag),
``evaluate`` (scores on a patch set), ``ask`` (questions for an operator,
:mod:`terragp.evaluation.traversability_ask`) and ``map`` (a PNG of a log's area, or
with ``--bag`` a map folder: PNG, ``.npz`` and a map bag). Each calls one library function:
:mod:`terragp.sim.arena_bag` (simulate), :mod:`terragp.terrain.training` (train
``--patches``), :mod:`terragp.terrain.from_bag` (train and map ``--bag``; the map's PNG is
drawn by :func:`terragp.evaluation.traversability_plots.traversability_map_figure`, passed in)
and :mod:`terragp.evaluation.traversability_reproduce` (reproduce, patches, evaluate, map
``--log``). Every model file is a ``terragp-model`` of kind ``traversability``, whichever path
trained it. ``--seed`` is the library's ``random_state``. Each prints a short summary, or the
whole result as JSON with ``--json``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from terragp._progress import progress_enabled
from terragp.cli._args import add_output_arguments, add_seed_argument, emit, float_in, int_in
from terragp.cli.config import (
    DEMONSTRATION_FLAGS,
    add_bag_config_arguments,
    config_from_args,
    config_keys_given,
)

__all__ = ["register"]

_FLAVOURS = "{mcap,sqlite3,ros1}"
_PAPER = "traversability from demonstration (Berczi et al. 2015)"
#: --max-train and --n-select: a GPC fit costs n^3 time and n^2 memory
FIT_SIZE = (10, 10_000)
#: --resolution-m: map cells from 5 cm (the patch is 1.25 m) to 100 m
RESOLUTION_M = (0.05, 100.0)


def _only_with_bag(args: argparse.Namespace, other: str, extra: dict[str, object]) -> None:
    """Refuse bag-only options when the command reads or writes ``other`` instead of a bag."""
    given = config_keys_given(args) + [flag for flag, value in extra.items() if value is not None]
    if given:
        verb, them = ("applies", "it") if len(given) == 1 else ("apply", "them")
        raise ValueError(f"{', '.join(given)} {verb} to --bag only, not to {other}; drop {them} "
                         "or use --bag")


def _default_flavour(bag: str, flavour: str | None) -> str:
    """``--flavour`` if given, else ``ros1`` for a name ending in ``.bag`` and ``mcap``
    otherwise."""
    if flavour is not None:
        return flavour
    return "ros1" if Path(bag).suffix == ".bag" else "mcap"


def _scheduler_arg(text: str) -> str:
    """``--scheduler``'s ``type=``: refuse a malformed value (or Dask missing) at parse time."""
    from terragp._scheduler import check_scheduler
    from terragp.errors import InputError

    try:
        check_scheduler(text)
    except InputError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return text


def _add_scheduler_argument(p: argparse.ArgumentParser) -> None:
    from terragp._scheduler import SCHEDULER_HELP

    p.add_argument("--scheduler", type=_scheduler_arg, default="serial", metavar="WHERE",
                   help=SCHEDULER_HELP + "; the same result wherever the fits run "
                   "(docs/scale-out.md)")


def _reproduce(args: argparse.Namespace) -> int:
    from terragp.evaluation.traversability_reproduce import reproduce_traversability

    m = reproduce_traversability(args.out, quick=args.quick, random_state=args.seed,
                                 force=args.force, scheduler=args.scheduler)
    from terragp.terrain.classifiers import METHODS

    methods = [k for k in METHODS if isinstance(m.get(k), dict)]
    mp = m["map"]
    gt = mp.get("roc_auc_vs_ground_truth")
    emit(args, m, f"{_PAPER}: report {args.out}/report.md",
         [("labelled patches", f"{m['n_patches']} ({m['n_untraversable']} untraversable)"),
          *((f"{k} ROC AUC / AP", f"{m[k]['roc_auc']:.3f} / {m[k]['average_precision']:.3f}")
            for k in methods),
          ("map (recommended)", f"{mp['method']}, coverage {100 * mp['coverage']:.0f} %"
           + (f", ROC AUC vs ground truth {gt:.3f}" if gt is not None else ""))])
    return 0


def _simulate(args: argparse.Namespace) -> int:
    if args.bag is not None:
        from terragp.sim.arena_bag import simulate_demonstration_bag

        res = simulate_demonstration_bag(args.bag, quick=args.quick, random_state=args.seed,
                                         flavour=_default_flavour(args.bag, args.flavour),
                                         force=args.force, config=config_from_args(args))
        emit(args, res, f"wrote the demonstration bag {res['bag']}")
        return 0
    from terragp.sim.arena_bag import simulate_demonstration_file

    _only_with_bag(args, "--out (a log .npz)", {"--flavour": args.flavour})
    res = simulate_demonstration_file(args.out, quick=args.quick, random_state=args.seed,
                                      force=args.force)
    emit(args, res, f"wrote the demonstration log {res['path']}")
    return 0


def _patches(args: argparse.Namespace) -> int:
    from terragp.evaluation.traversability_reproduce import build_patches

    res = build_patches(args.log, args.out, force=args.force)
    emit(args, res, f"wrote the patch set {res['path']}")
    return 0


def _train(args: argparse.Namespace) -> int:
    if args.bag is not None and len(args.bag) > 1:
        from terragp.terrain.multi_bag import train_traversability_from_bags

        res = train_traversability_from_bags(
            args.bag, args.out, config=config_from_args(args), method=args.method,
            random_state=args.seed, force=args.force, selection=args.selection,
            max_train=args.max_train, n_select=args.n_select, scheduler=args.scheduler)
        emit(args, res, f"wrote the {res['method']} model {res['model']} "
             f"({len(res['bags'])} bags, {res['n_patches']} patches)")
        return 0
    if args.bag is not None:
        from terragp.terrain.from_bag import train_traversability_from_bag

        res = train_traversability_from_bag(
            args.bag[0], args.out, config=config_from_args(args), method=args.method,
            random_state=args.seed, force=args.force, selection=args.selection,
            max_train=args.max_train, n_select=args.n_select,
            show_progress=progress_enabled(), scheduler=args.scheduler)
        emit(args, res, f"wrote the {res['method']} model {res['model']}")
        return 0
    from terragp.terrain.training import train_traversability_from_patches

    _only_with_bag(args, "--patches", {})
    res = train_traversability_from_patches(
        args.patches, args.out, method=args.method, max_train=args.max_train,
        random_state=args.seed, force=args.force, n_select=args.n_select,
        selection=args.selection, scheduler=args.scheduler)
    emit(args, res, f"wrote the {res['method']} model {res['path']}")
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from terragp.evaluation.traversability_reproduce import evaluate_model

    res = evaluate_model(args.model, args.patches)
    emit(args, res, f"{res.get('method', 'model')} on {args.patches}")
    return 0


def _map(args: argparse.Namespace) -> int:
    if args.bag is not None:
        from terragp.evaluation.traversability_plots import traversability_map_figure
        from terragp.terrain.from_bag import map_traversability_from_bag

        res = map_traversability_from_bag(
            args.bag, args.model, args.out, config=config_from_args(args), force=args.force,
            resolution_m=args.resolution_m, flavour=args.flavour or "mcap",
            figure=traversability_map_figure)
        emit(args, res, f"wrote the traversability map {args.out}")
        return 0
    from terragp.evaluation.traversability_reproduce import draw_map

    _only_with_bag(args, "--log", {"--flavour": args.flavour})
    res = draw_map(args.model, args.log, args.out, resolution_m=args.resolution_m,
                   force=args.force)
    emit(args, res, f"wrote the traversability map {res['path']}")
    return 0


def _ask(args: argparse.Namespace) -> int:
    from terragp.evaluation.traversability_ask import write_questions

    res = write_questions(args.model, args.log, args.out, n=args.n, force=args.force,
                          length_scale_m=args.length_scale_m, resolution_m=args.resolution_m)
    top = res["top"]
    emit(args, res, f"{res['n_questions']} questions ({res['method']}) in {res['out']}: "
         "questions.csv, questions.json, questions.png",
         [("first", "none" if top is None else
           f"x {top['x_m']:.2f} m, y {top['y_m']:.2f} m, yaw {top['yaw_rad']:.2f} rad, "
           f"p {top['p_untraversable']:.2f}, entropy {top['entropy']:.2f}, "
           f"weight {top['weight']:.2f}")])
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``traversability`` and its subcommands."""
    from terragp.terrain.classifiers import METHODS

    p = subparsers.add_parser(
        "traversability",
        help=f"learn {_PAPER}",
        description=f"{_PAPER[0].upper()}{_PAPER[1:]}: cell-height patches, GPC with the "
        "log-mean prior, SVM and GESTALT baselines, 10-fold protocol, ROC/PR/entropy figures "
        "and a traversability map.")
    sub = p.add_subparsers(dest="subcommand", metavar="SUBCOMMAND")
    p.set_defaults(func=lambda a: (p.print_help(file=sys.stderr), 2)[1])
    fit = f"between {FIT_SIZE[0]} and {FIT_SIZE[1]}"

    r = sub.add_parser("reproduce", help="run the whole experiment on a simulated demonstration",
                       description=f"Reproduce {_PAPER} on a simulated demonstration: "
                       "report.md, metrics.json and the figures in --out.")
    r.add_argument("--quick", action="store_true",
                   help="a small world and fewer folds (about half a minute instead of minutes)")
    add_seed_argument(r, "the simulated world, the folds and the fits")
    r.add_argument("--out", default="traversability_report", help="output folder")
    r.add_argument("--force", action="store_true", help="overwrite an existing report")
    _add_scheduler_argument(r)
    add_output_arguments(r)
    r.set_defaults(func=_reproduce)

    s = sub.add_parser(
        "simulate", help="simulate a demonstration: a log (.npz) or a ROS bag",
        description="Simulate a demonstration drive with stereo clouds, odometry, IMU and "
        "button presses, and write it as a log (--out LOG.npz) or as a ROS bag (--bag OUT).")
    where = s.add_mutually_exclusive_group(required=True)
    where.add_argument("--out", metavar="LOG", help="log file to write (.npz)")
    where.add_argument("--bag", metavar="OUT",
                       help="bag to write: a ROS 2 folder (mcap, sqlite3) or NAME.bag (ros1)")
    s.add_argument("--flavour", metavar=_FLAVOURS, default=None,
                   help="bag flavour with --bag (default: ros1 for a name ending in .bag, "
                   "else mcap)")
    s.add_argument("--quick", action="store_true",
                   help="a 20 m arena, a 45 m drive and 4 presses (seconds)")
    add_seed_argument(s, "the simulated world and drive")
    s.add_argument("--force", action="store_true", help="replace an existing log or bag")
    add_output_arguments(s)
    add_bag_config_arguments(s, DEMONSTRATION_FLAGS)
    s.set_defaults(func=_simulate)

    q = sub.add_parser("patches", help="build the labelled patch set of a log")
    q.add_argument("--log", required=True, help="demonstration log (.npz)")
    q.add_argument("--out", required=True, help="patch set to write (.npz)")
    q.add_argument("--force", action="store_true", help="overwrite an existing patch set")
    add_output_arguments(q)
    q.set_defaults(func=_patches)

    t = sub.add_parser(
        "train", help="train one method on a patch set or a demonstration bag",
        description="Train one method on a patch set (--patches) or on a demonstration bag "
        "(--bag: clouds, odometry or tf, joystick or weak labels) and write a terragp-model "
        "file of kind traversability; either kind of training gives the same file format.")
    src = t.add_mutually_exclusive_group(required=True)
    src.add_argument("--patches", metavar="PATCHES", help="patch set (.npz)")
    src.add_argument("--bag", metavar="BAG", nargs="+",
                     help="demonstration bag(s): ROS 1 .bag or ROS 2 folder (sqlite3, MCAP); "
                     "several bags train one model on all of their patches, each bag's "
                     "patches built as its own task (--scheduler)")
    t.add_argument("--out", required=True, metavar="MODEL",
                   help="model file to write (.npz, no pickle)")
    t.add_argument("--method", default="gpc_height", choices=list(METHODS),
                   help="classifier and features: GP classifier or SVM on cell heights or "
                   "GESTALT features, or the GESTALT heuristic")
    t.add_argument("--max-train", type=int_in(*FIT_SIZE), default=2000, metavar="N",
                   help=f"stratified subsample size for the fit, {fit} (GPC cost grows as n^3)")
    t.add_argument("--n-select", type=int_in(*FIT_SIZE), default=400, metavar="N",
                   help="patches per fit when scoring a grid point of the hyperparameter "
                   f"search, {fit}")
    t.add_argument("--selection", choices=["grid", "lml"], default="grid",
                   help="hyperparameters by grid search on validation ROC AUC, or "
                   "(GPC only) by Laplace-LML optimisation with the length-scale guard")
    add_seed_argument(t, "the subsample and the hyperparameter search")
    t.add_argument("--force", action="store_true", help="overwrite an existing model file")
    _add_scheduler_argument(t)
    add_output_arguments(t)
    add_bag_config_arguments(t, DEMONSTRATION_FLAGS)
    t.set_defaults(func=_train)

    e = sub.add_parser("evaluate", help="score a model on a patch set")
    e.add_argument("--model", required=True, metavar="MODEL",
                   help="traversability model file (from train)")
    e.add_argument("--patches", required=True, metavar="PATCHES",
                   help="labelled patch set to score it on (.npz, from patches)")
    add_output_arguments(e)
    e.set_defaults(func=_evaluate)

    m = sub.add_parser(
        "map", help="the traversability map of a log's or a bag's area",
        description="Map p(untraversable) and its normalized entropy over the area a log "
        "(--log: --out is a PNG) or a bag (--bag: --out is a folder that gets map.png, map.npz "
        "and a map bag with a nav_msgs/OccupancyGrid and a grid_map_msgs/GridMap) saw.")
    m.add_argument("--model", required=True, metavar="MODEL",
                   help="traversability model file (from train --patches or train --bag)")
    src = m.add_mutually_exclusive_group(required=True)
    src.add_argument("--log", metavar="LOG", help="demonstration log (.npz)")
    src.add_argument("--bag", metavar="BAG", help="demonstration bag (ROS 1 or ROS 2)")
    m.add_argument("--out", required=True,
                   help="PNG to write (--log) or output folder (--bag)")
    m.add_argument("--resolution-m", type=float_in(*RESOLUTION_M), default=0.5, metavar="M",
                   help=f"map cell size in m, between {RESOLUTION_M[0]:g} and "
                   f"{RESOLUTION_M[1]:g}")
    m.add_argument("--flavour", metavar=_FLAVOURS, default=None,
                   help="flavour of the map bag with --bag (default mcap; ros1 writes map.bag)")
    m.add_argument("--force", action="store_true", help="overwrite an existing map")
    add_output_arguments(m)
    add_bag_config_arguments(m, DEMONSTRATION_FLAGS)
    m.set_defaults(func=_map)

    a = sub.add_parser(
        "ask", help="ask for help: the poses the model is least sure of, near the path",
        description="Propose the poses whose patches a model is least sure of (normalized "
        "entropy times exp(-d^2 / (2 L^2)), d the distance to the log's driven path) for an "
        "operator to label: questions.csv, questions.json and questions.png in --out.")
    a.add_argument("--model", required=True, metavar="MODEL",
                   help="traversability model file (from train)")
    a.add_argument("--log", required=True, metavar="LOG", help="demonstration log (.npz)")
    a.add_argument("--n", type=int_in(1, 100_000), default=20, metavar="N",
                   help="number of questions (at least 1)")
    a.add_argument("--length-scale-m", type=float_in(0.01, 1000.0), default=2.0, metavar="L",
                   help="L of the weight exp(-d^2 / (2 L^2)) on the distance to the path (m)")
    a.add_argument("--resolution-m", type=float_in(*RESOLUTION_M), default=0.5, metavar="M",
                   help="map cell size in m (the candidate poses)")
    a.add_argument("--out", default="questions", help="output folder")
    a.add_argument("--force", action="store_true", help="replace earlier questions in --out")
    add_output_arguments(a)
    a.set_defaults(func=_ask)
