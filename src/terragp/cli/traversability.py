"""``terragp traversability``: seed 000's pipeline, whole or stage by stage.

``reproduce`` runs everything on a simulated demonstration; the stages run on a user's own log:
``simulate`` (a log ``.npz``), ``patches`` (the labelled patch set), ``train`` (a model file),
``evaluate`` (scores on a patch set) and ``map`` (a PNG of the area). Each calls one library
function of :mod:`terragp.evaluation.traversability_experiment`.
"""

from __future__ import annotations

import argparse
import json
import sys

__all__ = ["register"]


def _print(d: dict) -> None:
    print(json.dumps(d, indent=2, default=str))


def _reproduce(args: argparse.Namespace) -> int:
    from terragp.evaluation.traversability_experiment import reproduce_traversability

    m = reproduce_traversability(args.out, quick=args.quick, seed=args.seed, force=args.force)
    keys = ("roc_auc", "average_precision", "median_entropy_correct", "median_entropy_wrong",
            "train_s", "predict_s")
    rows = {k: {kk: round(m[k][kk], 4) for kk in keys} for k in m
            if isinstance(m[k], dict) and "roc_auc" in m[k] and "selection" in m[k]
            and k in ("gpc_height", "gpc_gestalt", "svm_height", "svm_gestalt",
                      "heuristic_gestalt")}
    _print({"report": f"{args.out}/report.md", "n_patches": m["n_patches"],
            "n_untraversable": m["n_untraversable"], "methods": rows})
    return 0


def _simulate(args: argparse.Namespace) -> int:
    from terragp.evaluation.traversability_experiment import simulate_log

    _print(simulate_log(args.out, quick=args.quick, seed=args.seed, force=args.force))
    return 0


def _patches(args: argparse.Namespace) -> int:
    from terragp.evaluation.traversability_experiment import build_patches

    _print(build_patches(args.log, args.out, force=args.force))
    return 0


def _train(args: argparse.Namespace) -> int:
    from terragp.evaluation.traversability_experiment import train_model

    _print(train_model(args.patches, args.out, method=args.method, max_train=args.max_train,
                       seed=args.seed, force=args.force, n_select=args.n_select))
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from terragp.evaluation.traversability_experiment import evaluate_model

    _print(evaluate_model(args.model, args.patches))
    return 0


def _map(args: argparse.Namespace) -> int:
    from terragp.evaluation.traversability_experiment import draw_map

    _print(draw_map(args.model, args.log, args.out, spacing_m=args.spacing, force=args.force))
    return 0


def register(subparsers) -> None:
    """Add ``traversability`` and its subcommands."""
    from terragp.terrain.classifiers import METHODS

    p = subparsers.add_parser(
        "traversability",
        help="learn terrain traversability from a human demonstration (seed 000)",
        description="Seed 000: cell-height patches, GPC with the log-mean prior, SVM and GESTALT "
        "baselines, 10-fold protocol, ROC/PR/entropy figures and a traversability map.")
    sub = p.add_subparsers(dest="stage", metavar="STAGE")
    p.set_defaults(func=lambda a: (p.print_help(file=sys.stderr), 2)[1])

    r = sub.add_parser("reproduce", help="run the whole experiment on a simulated demonstration")
    r.add_argument("--quick", action="store_true", help="small world, about a minute")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--out", default="traversability_report", help="output folder")
    r.add_argument("--force", action="store_true", help="overwrite an existing report")
    r.set_defaults(func=_reproduce)

    s = sub.add_parser("simulate", help="simulate a demonstration log (.npz)")
    s.add_argument("--out", required=True, help="log file to write (.npz)")
    s.add_argument("--quick", action="store_true")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--force", action="store_true")
    s.set_defaults(func=_simulate)

    q = sub.add_parser("patches", help="build the labelled patch set of a log")
    q.add_argument("--log", required=True, help="demonstration log (.npz)")
    q.add_argument("--out", required=True, help="patch set to write (.npz)")
    q.add_argument("--force", action="store_true")
    q.set_defaults(func=_patches)

    t = sub.add_parser("train", help="train one method on a patch set")
    t.add_argument("--patches", required=True)
    t.add_argument("--out", required=True, help="model file to write (.npz, no pickle)")
    t.add_argument("--method", default="gpc_height", choices=list(METHODS))
    t.add_argument("--max-train", type=int, default=2000,
                   help="stratified subsample size for the fit (GPC cost grows as n^3)")
    t.add_argument("--n-select", type=int, default=400,
                   help="patches per fit when scoring a grid point of the hyperparameter search")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--force", action="store_true")
    t.set_defaults(func=_train)

    e = sub.add_parser("evaluate", help="score a model on a patch set")
    e.add_argument("--model", required=True)
    e.add_argument("--patches", required=True)
    e.set_defaults(func=_evaluate)

    m = sub.add_parser("map", help="draw the traversability map of a log's area")
    m.add_argument("--model", required=True)
    m.add_argument("--log", required=True)
    m.add_argument("--out", required=True, help="PNG to write")
    m.add_argument("--spacing", type=float, default=0.5, help="grid spacing (m)")
    m.add_argument("--force", action="store_true")
    m.set_defaults(func=_map)
