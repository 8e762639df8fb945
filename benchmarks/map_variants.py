"""Experiment: two changes to the map's learner, scored against the simulator's ground truth.

Not a speed benchmark: it redraws ``terragp traversability reproduce``'s map of a seed with
variants of the two noise-aware GPCs (docs/traversability.md, "Two more things tried" and
"Where seed 0's height GPC loses"):

1. **Training at more headings.** Every driven (traversable) patch is also added turned by
   180 degrees (``rev``: the robot could have driven it backwards), or by 90, 180 and 270 degrees
   (``quarter``: driven terrain is safe at every heading, as the map's ground truth assumes).
   Press patches keep their own heading only: a step the robot could not climb may be one it
   could drive down.
2. **The mean of the two robust GPCs' maps** (``p = (p_height + p_gestalt) / 2`` per cell and
   heading, the worst heading taken after the mean).
3. **The heuristic as the prior mean** (``prior_mean``): the height GPC's log mean taken over
   the heuristic's score instead of the patch's norm, ``m(x) = theta1 log(theta2 s(x)^2)`` with
   ``s = max(slope / slope_max, roughness / roughness_max, step / step_max)`` (the run's
   fold-median thresholds), ``theta1, theta2`` fitted to the labels as
   :func:`terragp.terrain.classifiers.fit_log_mean` fits the norm's. Far from the labels the
   map then falls back to the heuristic instead of to the norm.
4. **Class-conditional label noise** (``label_noise``): the robust likelihood's symmetric
   ``epsilon / 2`` floor replaced by one per label, ``p(y = 1 | f) = rho0 + (1 - rho0 - rho1)
   sigma(f)`` (Natarajan et al. 2013): ``rho0`` the share of safe terrain labelled
   untraversable (the poses ahead of a press that are safe), ``rho1`` of hazards labelled
   traversable (driven over). ``(rho0, rho1) = (0.05, 0.05)`` is the default robust GPC.

5. **Press label noise by distance ahead** (``press_noise``): ``rho0`` per press pose, by the
   quartile of its distance ahead of the robot, and ``rho1`` for the driven poses, each the
   share the run's out-of-fold predictions of the same method (its ``validation_predictions.npz``)
   call wrong (one EM step of the label-noise model: no ground truth read), clipped to
   ``[0.01, 0.45]``. Near poses of a press may be the hazard's safe rim, far ones the hazard.

``lml_params`` refits the robust GPCs with the fold-median ``theta3, theta4`` of the protocol's
guarded LML selection (``metrics.json`` key ``lml_selection``) instead of the grid's.

``committee`` asks the simulated operator where the two robust GPCs disagree most (query by
committee) and prints each method's log loss on the answers; it also prints two label
criteria of the run's out-of-fold predictions (driven poses, and presses as bags of poses).

``oracle`` is a diagnosis that reads the ground truth, never a method: the robust GPCs trained
with the press poses that are truly safe dropped (``no safe press``), and with every label
replaced by the ground truth at its pose (``true labels``). It bounds what any label model of the
press could gain.

``footprint`` is a third representation, the robot stood on the patch (a Grizzly's geometry,
the simulator's robot: wheelbase 1.1 m, track 0.9 m, 0.2 m wheel contacts, a 0.9 x 0.6 m belly):
each wheel's contact height is the highest cell its contact square overlaps, the supporting
plane the least-squares plane through the four contacts, and the features the plane's tilt, the
largest wheel distance from it and the highest belly cell above it (:func:`footprint_features`),
the quasi-static limits of a wheeled robot. It is learned by the robust GPC (per-feature origin
scaling, log mean fitted to the labels) at two fixed points of the protocol's grid, ``(theta3,
theta4) = (3, 3)`` and ``(30, 3)``; besides its map it prints the pooled out-of-fold label log
loss over the run's own folds, the recommendation's criterion, against the run's robust GPCs'.

``newton_cap`` refits the two robust GPCs with the library's cap of 100 Newton iterations on
the Laplace mode and with 1000 (docs/traversability.md, the Newton warnings): whether each fit
stopped at the cap, each map, and how far the two maps' probabilities are apart.

``fringe`` is a diagnosis, not a variant: for the three methods' own maps it prints, for the
truly safe cells by their distance to the nearest truly untraversable cell, the share the map
calls untraversable (p > 0.5) and their median p (where a map loses ROC AUC).

Each map model uses the fold-median hyperparameters of a finished ``reproduce`` run of the same
seed (``--from DIR``: its ``metrics.json``), and is scored as ``reproduce`` scores its maps
(:func:`terragp.evaluation.traversability_mapscore.map_scores`, ground truth in the map's
odometry frame). Nothing here feeds back into the library's defaults.

Usage (from the repository root)::

    terragp traversability reproduce --seed 0 --out /tmp/r0
    python benchmarks/map_variants.py --seed 0 --from /tmp/r0 [--variants turns mean ...]
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import numpy as np

METHODS = ("gpc_height_robust", "gpc_gestalt_robust", "heuristic_gestalt")
TURNS = {"own": [], "rev": [4], "quarter": [2, 4, 6]}  # k of 8 headings: 2 pi k / 8
VARIANTS = ("turns", "mean", "prior_mean", "label_noise", "press_noise", "fringe", "oracle",
            "lml_params", "committee", "footprint", "newton_cap")
#: Newton iteration caps of the ``newton_cap`` variant: the library's default, and a larger one.
NEWTON_CAPS = (100, 1000)
#: The robot of the ``footprint`` variant (the simulator's RobotModel: a Grizzly).
GRIZZLY = {"wheelbase_m": 1.1, "track_m": 0.9, "wheel_patch_m": 0.2, "belly_length_m": 0.9,
           "belly_width_m": 0.6}
#: (rho0, rho1) of the label-noise variant; the first is the default robust likelihood.
NOISE_RATES = ((0.05, 0.05), (0.15, 0.02), (0.3, 0.02), (0.45, 0.01))


def flip_logistic(rho0, rho1: float):
    """``p(y = +1 | f) = rho0 + c sigma(f)``, ``p(y = -1 | f) = rho1 + c sigma(-f)``,
    ``c = 1 - rho0 - rho1``: :class:`terragp.gp.RobustLogistic`'s derivatives with the floor
    ``epsilon / 2`` made ``rho0`` or ``rho1`` by the label (the two agree at ``rho0 = rho1 =
    epsilon / 2``; its ``predict_proba`` is the class's, ``sigma`` under the Gaussian).
    ``rho0`` may be an array, one floor per training label (the fit's ``y``)."""
    from scipy.special import expit, log_expit

    from terragp.gp.likelihoods import RobustLogistic

    class FlipLogistic(RobustLogistic):
        def __init__(self) -> None:
            super().__init__(float(np.mean(rho0)) + rho1)  # (its name only: derivatives below)

        def derivatives(self, y, f):
            r0 = rho0
            if np.ndim(rho0) and np.shape(rho0) != np.shape(y):
                raise ValueError(f"rho0 has one floor per training label ({np.shape(rho0)}), "
                                 f"but the labels are {np.shape(y)}")
            r = np.where(y > 0, r0, rho1)
            a = 1.0 - r0 - rho1
            z = y * f
            s = expit(z)
            g = s * (1.0 - s)
            lp = np.logaddexp(np.log(r), np.log(a) + log_expit(z))
            q = a * g / (r + a * s)
            u = 1.0 - 2.0 * s
            return lp, y * q, q * u - q * q, y * (q * (u * u - 2.0 * g) - 3.0 * q * q * u
                                                  + 2.0 * q ** 3)

    return FlipLogistic()


def heuristic_log_mean(theta1: float, theta2: float, scale: float, thresholds: np.ndarray):
    """The log mean over the heuristic's score of an origin-scaled height patch."""
    from terragp.gp.means import LogMean
    from terragp.terrain.gestalt import gestalt_features

    class HeuristicLogMean(LogMean):
        def _log_term(self, X):
            s = np.max(gestalt_features(np.asarray(X) * scale) / thresholds, axis=1)
            return np.log(self.theta2 * np.maximum(s * s, self.min_sq_norm))

    return HeuristicLogMean(theta1, theta2, theta1_bounds="fixed", theta2_bounds="fixed")


def footprint_features(heights: np.ndarray, cell_size_m: float = 0.25, *, wheelbase_m: float,
                       track_m: float, wheel_patch_m: float, belly_length_m: float,
                       belly_width_m: float) -> np.ndarray:
    """Tilt (deg), wheel lift (m) and belly intrusion (m) of the robot standing on each
    (N, n*n) cell-height patch (rows along the heading, rear to front; columns right to left).

    A cell lies under a wheel's contact square, or under the belly, where the two overlap; the
    contact height is the highest such cell. With 5 x 5 cells of 0.25 m and a Grizzly's wheels
    at (+-0.55, +-0.45) m, a contact is the higher of the corner cell and its neighbour towards
    the centreline, and the belly is the middle three columns. The plane is fitted at the
    wheels' positions, not at the cells' centres, so on a uniform slope the tilt comes out about
    10 % low (11.3 deg on a 12.6 deg plane); the learner sets its own limits, so a scale does
    not matter to it.
    """
    from terragp.terrain.gestalt import cell_centres

    H = np.asarray(heights, dtype=float)
    n = int(round(np.sqrt(H.shape[1])))
    u, v = cell_centres(n, cell_size_m)
    corners = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]]) * [wheelbase_m / 2, track_m / 2]
    reach = 0.5 * (cell_size_m + wheel_patch_m)
    wheels = [(np.abs(u - a) < reach) & (np.abs(v - b) < reach) for a, b in corners]
    belly = ((np.abs(u) < 0.5 * (cell_size_m + belly_length_m))
             & (np.abs(v) < 0.5 * (cell_size_m + belly_width_m)))
    if not all(w.any() for w in wheels):
        raise SystemExit("the footprint does not lie on the patch: a wheel overlaps no cell")
    contact = np.stack([H[:, w].max(axis=1) for w in wheels], axis=1)  # (N, 4)
    A = np.column_stack([np.ones(4), corners])  # z = a + b u + c v, least squares
    coef = contact @ np.linalg.pinv(A).T
    lift = np.abs(contact - coef @ A.T).max(axis=1)
    tilt = np.degrees(np.arctan(np.hypot(coef[:, 1], coef[:, 2])))
    plane = coef[:, :1] + coef[:, 1:2] * u[belly] + coef[:, 2:3] * v[belly]
    return np.stack([tilt, lift, (H[:, belly] - plane).max(axis=1)], axis=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--from", dest="run", required=True,
                    help="folder of a finished `terragp traversability reproduce --seed S` run")
    ap.add_argument("--variants", nargs="+", choices=VARIANTS, default=list(VARIANTS))
    args = ap.parse_args()

    from terragp._threads import limit_blas_threads
    from terragp.evaluation.traversability_mapscore import ground_truth_map, map_scores
    from terragp.evaluation.traversability_protocol import ExperimentConfig
    from terragp.evaluation.traversability_reproduce import reproduction_map_patches
    from terragp.sim import arena_from_log, simulate_demonstration
    from terragp.terrain.classifiers import REPRESENTATION, with_inducing
    from terragp.terrain.labels import DRIVEN
    from terragp.terrain.maps import traversability_map
    from terragp.terrain.patches import build_patch_set
    from terragp.terrain.training import fit_traversability

    metrics = json.loads((Path(args.run) / "metrics.json").read_text())
    if int(metrics.get("seed", -1)) != args.seed or metrics.get("quick"):
        raise SystemExit(f"{args.run} is not a default-size run of seed {args.seed}")
    cfg = ExperimentConfig()
    t0 = time.perf_counter()
    log = simulate_demonstration(random_state=args.seed)
    arena = arena_from_log(log)
    ps = build_patch_set(log, arena=arena, n_headings=8, show_progress=False)
    h = arena.half_extent_m
    grid = reproduction_map_patches(log, cfg, (-h, h, -h, h))
    print(f"seed {args.seed}: {len(ps)} patches at 8 headings, map grid "
          f"({time.perf_counter() - t0:.0f} s)", flush=True)
    gt = None
    per_heading: dict[str, np.ndarray] = {}
    tmaps: dict = {}
    print(f"{'method':20s} {'training':8s} {'n_train':>7s} {'ROC AUC':>8s} "
          f"{'p hazard':>8s} {'p safe':>7s} {'coverage':>8s}")

    def report(name: str, turn: str, n: int, p: np.ndarray) -> None:
        s = map_scores(p, gt)
        print(f"{name:20s} {turn:8s} {n:7d} {s['roc_auc_vs_ground_truth']:8.4f} "
              f"{s['median_p_untraversable_at_untraversable']:8.3f} "
              f"{s['median_p_untraversable_at_traversable']:7.3f} {s['coverage']:8.3f}",
              flush=True)

    with limit_blas_threads(1):
        for m in METHODS:
            rep = REPRESENTATION[m]
            X0, XK, y0 = ps.features(rep), ps.features_at_headings(rep), ps.y
            driven = (ps.source == DRIVEN) & (y0 == 0)
            turns = list(TURNS.items()) if m.endswith("_robust") and "turns" in args.variants \
                else [("own", [])]
            if m.endswith("_robust") and "lml_params" in args.variants:
                turns.append(("lml", []))
            for turn, ks in turns:
                Xs, ys = [X0], [y0]
                for k in ks:  # the driven patches turned by 2 pi k / 8, where complete
                    ok = driven & np.all(np.isfinite(XK[k]), axis=1)
                    Xs.append(XK[k][ok])
                    ys.append(np.zeros(int(ok.sum()), dtype=np.int64))
                X, y = np.concatenate(Xs), np.concatenate(ys)
                hp = dict(metrics[m]["hyperparameters_median"])
                if turn == "lml":  # the fold-median of the guarded LML selection's theta3, 4
                    th = metrics["lml_selection"][m]["theta"]
                    hp.update({q: float(np.median([t[q] for t in th]))
                               for q in ("theta3", "theta4")})
                params = with_inducing(m, hp, len(y), cfg.map_n_inducing)
                fit = fit_traversability(X, y, m, params=params, max_train=None,
                                         random_state=args.seed, blas_threads=1)
                tmap = traversability_map(None, fit.classifier.predict_proba, rep,
                                          patches=grid)
                if gt is None:
                    gt, _ = ground_truth_map(arena, log, tmap.x_m, tmap.y_m,
                                             cfg.map_resolution_m, tmap.heading_rad,
                                             frame="odom", headings_rad=tmap.headings,
                                             cell_stamp_ns=grid.cell_stamp_ns)
                if turn == "own":
                    per_heading[m] = tmap.probability_per_heading
                    tmaps[m] = tmap
                report(m, turn, len(y), tmap.probability)
        if {"prior_mean", "label_noise", "press_noise", "oracle", "newton_cap"} & set(
                args.variants):
            _likelihood_and_mean_variants(args, metrics, ps, grid, cfg, report)
        if "footprint" in args.variants:
            _footprint(args, ps, grid, cfg, report)
    if "fringe" in args.variants:
        _fringe(per_heading, gt, cfg.map_resolution_m)
        _label_weights(Path(args.run) / "validation_predictions.npz")
    if "committee" in args.variants:
        _bag_log_loss(Path(args.run) / "validation_predictions.npz", ps.press_index)
        _committee(tmaps, arena, log, gt)
    if "mean" in args.variants:
        mean = 0.5 * (per_heading["gpc_height_robust"] + per_heading["gpc_gestalt_robust"])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # cells with no complete heading
            worst = np.nanmax(mean, axis=0)  # the map's rule: the worst heading
        report("mean of robust GPCs", "own", len(ps), worst)


def _footprint(args, ps, grid, cfg, report) -> None:
    """The ``footprint`` variant: the robust GPC on :func:`footprint_features`, its map and its
    pooled out-of-fold label log loss over the run's folds (the recommendation's criterion)."""
    from terragp.evaluation.traversability_mapscore import recommend_method
    from terragp.gp import RobustLogistic
    from terragp.terrain.classifiers import DEFAULT_ROBUST_EPSILON as eps
    from terragp.terrain.classifiers import OriginScaler, fit_log_mean
    from terragp.terrain.maps import traversability_map

    cell = float(ps.config.get("patch", {}).get("cell_size_m", 0.25))

    def feats(H: np.ndarray) -> np.ndarray:
        return footprint_features(H, cell, **GRIZZLY)

    def fit(F: np.ndarray, y: np.ndarray, t3: float, t4: float):
        sc = OriginScaler(per_feature=True).fit(F)
        Z = sc.transform(F)
        est = fixed_gpc(t3, t4, fixed_log_mean(fit_log_mean(Z, y)), RobustLogistic(eps), y.size,
                        args.seed, cfg.map_n_inducing).fit(Z, y)
        return lambda X: est.predict_proba(sc.transform(X))[:, 1]

    v = np.load(Path(args.run) / "validation_predictions.npz")
    y, pi, fold = ps.y, v["patch_index"], v["fold"]
    if not np.array_equal(v["y"], y[pi]):
        raise SystemExit(f"{args.run} does not belong to this seed's patch set")
    F = feats(ps.features("height"))
    oof = {m: {"y": v["y"], "p": v[f"p_{m}"]} for m in ("gpc_height_robust", "gpc_gestalt_robust")}
    for t3, t4 in ((3.0, 3.0), (30.0, 3.0)):
        p = np.empty(pi.size)
        for k in np.unique(fold):  # the run's own folds: each predicted by the other nine
            te = fold == k
            p[te] = fit(F[pi[~te]], y[pi[~te]], t3, t4)(F[pi[te]])
        oof[f"footprint_{t3:g}_{t4:g}_robust"] = {"y": v["y"], "p": p}
        predict = fit(F, y, t3, t4)
        tmap = traversability_map(None, lambda X, f=predict: f(feats(X)), "height",
                                  patches=grid)
        report("gpc_footprint_rob", f"{t3:g}/{t4:g}", len(y), tmap.probability)
    best, scores = recommend_method(oof)  # the recommendation's own criterion and choice
    print("out-of-fold label log loss (the recommendation's criterion): " + "; ".join(
        f"{m} {sc['validation_label_log_loss']:.4f}" for m, sc in scores.items())
        + f"; it would recommend {best}", flush=True)


def _bag_log_loss(path: Path, press_index: np.ndarray) -> None:
    """Two label criteria from the out-of-fold predictions of a run: the log loss at the driven
    poses (labels that are right: driven over), and the multiple-instance log loss of each
    press, ``-log(1 - prod_i (1 - q_i))`` over its poses ("the hazard is somewhere ahead"),
    ``q = epsilon / 2 + (1 - epsilon) p`` the robust GPCs' label probability."""
    from terragp.terrain.classifiers import DEFAULT_ROBUST_EPSILON as eps

    v = np.load(path)
    pid = np.asarray(press_index)[v["patch_index"]]
    drv = pid < 0
    for m in ("gpc_height_robust", "gpc_gestalt_robust"):
        q = eps / 2 + (1 - eps) * np.clip(v[f"p_{m}"], 1e-12, 1 - 1e-12)
        bags = [-np.log1p(-np.prod(1.0 - q[pid == j])) for j in np.unique(pid[~drv])]
        print(f"{m}: driven poses' log loss {-np.mean(np.log1p(-q[drv])):.4f} (floor "
              f"{-np.log1p(-eps / 2):.4f}), presses' multiple-instance log loss "
              f"{np.mean(bags):.1e} ({len(bags)} presses)", flush=True)


def _committee(tmaps: dict, arena, log, gt: np.ndarray, n_list=(5, 10, 20, 50)) -> None:
    """Questions where the two robust GPCs disagree most (``|p_height - p_gestalt|`` at a cell
    and heading, times the ask weight ``exp(-d^2 / 2 L^2)``; one per cell), answered by the
    simulated operator; each method's log loss on the answers, and its map's ROC AUC on the
    cells not asked."""
    from terragp.evaluation.traversability_ask import simulated_answers
    from terragp.evaluation.traversability_mapscore import map_scores
    from terragp.terrain.ask import best_per_cell, question_scores

    a, b = tmaps["gpc_height_robust"], tmaps["gpc_gestalt_robust"]
    pa, pb = a.probability_per_heading, b.probability_per_heading
    k, ix, iy = np.nonzero(np.isfinite(pa) & np.isfinite(pb))
    path = np.asarray(log.odometry.position, dtype=float)[:, :2]
    w = question_scores(a.x_m[ix], a.y_m[iy], pa[k, ix, iy], path)["weight"]
    score = np.abs(pa[k, ix, iy] - pb[k, ix, iy]) * w
    best = best_per_cell(ix * a.y_m.size + iy, score, max(n_list))
    qs = [{"ix": int(ix[i]), "iy": int(iy[i]), "yaw_rad": float(a.headings[k[i]])} for i in best]
    ans = simulated_answers(arena, log, a, qs)
    print(f"committee: {len(qs)} questions, share untraversable {ans.mean():.2f}, "
          f"mean |p_h - p_g| {np.mean(np.abs(pa[k, ix, iy] - pb[k, ix, iy])[best]):.2f}")
    for n in n_list:
        line = []
        for m, t in tmaps.items():
            p = np.clip(t.probability_per_heading[k[best[:n]], ix[best[:n]], iy[best[:n]]],
                        1e-6, 1 - 1e-6)
            y = ans[:n]
            ll = float(-np.mean(y * np.log(p) + (1 - y) * np.log1p(-p)))
            pm = np.array(t.probability, dtype=float)
            pm[ix[best[:n]], iy[best[:n]]] = np.nan
            auc = map_scores(pm, gt)["roc_auc_vs_ground_truth"]
            line.append(f"{m[:12]} ll {ll:.3f} auc(not asked) {auc:.4f}")
        print(f"  n={n:3d}: " + " | ".join(line), flush=True)


def _fringe(per_heading: dict, gt: np.ndarray, resolution_m: float) -> None:
    """Safe cells by distance to the nearest untraversable one: share with p > 0.5, median p."""
    from scipy.ndimage import distance_transform_edt

    hazard = np.nan_to_num(gt, nan=0.0) == 1
    dist = distance_transform_edt(~hazard) * resolution_m
    r = float(resolution_m)  # next to a hazard (edge or corner), two cells away, further
    bands = ((0.0, 1.5 * r), (1.5 * r, 2.5 * r), (2.5 * r, np.inf))
    print("safe cells by distance to the nearest hazard cell: share p > 0.5 / median p")
    print(f"{'method':20s} " + " ".join(f"{f'{lo:.2g}-{hi:.2g} m':>16s}" for lo, hi in bands)
          + f" {'hazards: median p':>18s}")
    for m, P in per_heading.items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # cells with no complete heading
            p = np.nanmax(P, axis=0)
        ok = np.isfinite(p) & np.isfinite(gt)
        cols = []
        for lo, hi in bands:
            sel = ok & (gt == 0) & (dist > lo) & (dist <= hi)
            cols.append(f"{int(sel.sum()):5d} {np.mean(p[sel] > 0.5):5.3f} "
                        f"{np.median(p[sel]):4.2f}" if sel.any() else f"{'-':>16s}")
        print(f"{m:20s} " + " ".join(cols)
              + f" {np.median(p[ok & (gt == 1)]):18.3f}", flush=True)


def _label_weights(path: Path) -> None:
    """What the labels say of mixing the two robust GPCs: a logistic regression of the
    demonstration labels on the logits of their pooled out-of-fold predictions; prints the
    height GPC's share ``w_height / (w_height + w_gestalt)`` of the fitted weights."""
    from scipy.special import logit
    from sklearn.linear_model import LogisticRegression

    v = np.load(path)
    L = np.stack([logit(np.clip(v[f"p_{m}"], 1e-6, 1 - 1e-6))
                  for m in ("gpc_height_robust", "gpc_gestalt_robust")], axis=1)
    w = LogisticRegression(C=np.inf, max_iter=1000).fit(L, v["y"]).coef_[0]
    print(f"labels' logit mix of the robust GPCs (out-of-fold): height share "
          f"{w[0] / w.sum():.2f} (weights {w[0]:.3f}, {w[1]:.3f})", flush=True)
    press = v["y"] == 1
    edges = (0.0, 0.6, 1.0, 1.4, np.inf)
    cells = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        sel = press & (v["ahead_m"] >= lo) & (v["ahead_m"] < hi)
        cells.append(f"{lo:g}-{hi:g} m: {v['gt_untraversable'][sel].mean():.2f} of "
                     f"{int(sel.sum())}" if sel.any() else f"{lo:g}-{hi:g} m: none")
    print("press poses untraversable by the ground truth, by distance ahead: "
          + "; ".join(cells), flush=True)


def _press_noise(path: Path, method: str, y: np.ndarray, ahead_m: np.ndarray
                 ) -> tuple[np.ndarray, float, list[str]]:
    """Variant 5's floors: ``rho0`` per label (press poses by the quartile of their distance
    ahead; 0.05 at driven ones, where it is not used) and ``rho1``, from the out-of-fold
    terrain probabilities ``p`` of ``method``: the mean of ``1 - p`` over a bin's press poses
    and of ``p`` over the driven ones."""
    v = np.load(path)
    if not np.array_equal(v["y"], y[v["patch_index"]]):
        raise SystemExit(f"{path} does not belong to this seed's patch set")
    p = np.full(y.size, np.nan)
    p[v["patch_index"]] = v[f"p_{method}"]
    press = y == 1
    edges = np.quantile(ahead_m[press], [0.0, 0.25, 0.5, 0.75, 1.0])
    b = np.clip(np.searchsorted(edges, ahead_m, side="right") - 1, 0, 3)
    rho0 = np.full(y.size, 0.05)
    bins = []
    for k in range(4):
        sel = press & (b == k)
        r = float(np.clip(np.nanmean(1.0 - p[sel]), 0.01, 0.45))
        rho0[sel] = r
        bins.append(f"{edges[k]:.2f}-{edges[k + 1]:.2f} m: {r:.3f}")
    return rho0, float(np.clip(np.nanmean(p[~press]), 0.01, 0.45)), bins


def _likelihood_and_mean_variants(args, metrics, ps, grid, cfg, report) -> None:
    """Variants 3 and 4: the robust GPCs with another prior mean or label-noise model, the
    run's fold-median ``theta3, theta4``, all patches (sparse above ``cfg.map_n_inducing``)."""
    from terragp.terrain.classifiers import OriginScaler, fit_log_mean
    from terragp.terrain.gestalt import gestalt_features
    from terragp.terrain.maps import traversability_map

    hh = metrics["heuristic_gestalt"]["hyperparameters_median"]
    thr = np.array([hh["slope_max_deg"], hh["roughness_max_m"], hh["step_max_m"]])
    for m in ("gpc_height_robust", "gpc_gestalt_robust"):
        rep = "height" if m == "gpc_height_robust" else "gestalt"
        X, y = ps.features(rep), ps.y
        sc = OriginScaler(per_feature=rep == "gestalt").fit(X)
        Z = sc.transform(X)
        hp = metrics[m]["hyperparameters_median"]
        every = np.ones(y.size, dtype=bool)
        runs = []  # (name, prior mean, likelihood, patches fitted, their labels)
        caps = {}  # name: max_iter_newton (the library's default where absent)
        if "label_noise" in args.variants:
            th = fit_log_mean(Z, y)
            runs += [(f"rho {r0:g}/{r1:g}", fixed_log_mean(th), flip_logistic(r0, r1), every, y)
                     for r0, r1 in NOISE_RATES]
        if "press_noise" in args.variants:
            r0, r1, bins = _press_noise(Path(args.run) / "validation_predictions.npz", m, y,
                                        ps.ahead_m)
            print(f"{m}: rho0 by distance ahead {bins}, rho1 {r1:.3f}", flush=True)
            runs.append(("press dist", fixed_log_mean(fit_log_mean(Z, y)), flip_logistic(r0, r1),
                         every, y))
        if "oracle" in args.variants:  # reads the ground truth: a bound, not a method
            g = np.asarray(ps.gt_untraversable, dtype=np.int64)
            for name, sel, yy in (("no safe press", (y == 0) | (g == 1), y),
                                  ("true labels", g >= 0, g)):
                runs.append((name, fixed_log_mean(fit_log_mean(Z[sel], yy[sel])),
                             flip_logistic(0.05, 0.05), sel, yy))
        if "prior_mean" in args.variants and rep == "height":
            s = np.max(gestalt_features(X) / thr, axis=1)
            th1, th2 = fit_log_mean(Z, y, sq_norm=s * s)
            runs.append(("heur mean", heuristic_log_mean(th1, th2, float(sc.scale_[0]), thr),
                         flip_logistic(0.05, 0.05), every, y))
        if "newton_cap" in args.variants:
            th = fit_log_mean(Z, y)
            for cap in NEWTON_CAPS:
                runs.append((f"cap {cap}", fixed_log_mean(th), flip_logistic(0.05, 0.05), every,
                             y))
                caps[f"cap {cap}"] = cap
        capped = {}
        for name, mean, lik, sel, yy in runs:
            n = int(sel.sum())
            kw = {"max_iter_newton": caps[name]} if name in caps else {}
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                est = fixed_gpc(hp["theta3"], hp["theta4"], mean, lik, n, args.seed,
                                cfg.map_n_inducing, **kw).fit(Z[sel], yy[sel])
            stalls = [str(w.message) for w in caught if "Newton iterations" in str(w.message)]
            tmap = traversability_map(None, lambda Xq, e=est, s=sc: e.predict_proba(
                s.transform(Xq))[:, 1], rep, patches=grid)
            report(m, name, n, tmap.probability)
            if stalls or name in caps:  # every fit's Newton stop, not only the caps variant's
                print(f"  {'stopped at the cap: ' + stalls[0][:150] if stalls else 'converged'}",
                      flush=True)
            if name in caps:
                capped[name] = tmap.probability_per_heading
        if len(capped) == 2:
            d = np.abs(np.subtract(*capped.values()))
            d = d[np.isfinite(d)]
            print(f"  {m}: caps {NEWTON_CAPS[0]} / {NEWTON_CAPS[1]}, |p difference| over "
                  f"{d.size} cells x headings: max {d.max():.3g}, median {np.median(d):.1e}, "
                  f"share > 0.1 {np.mean(d > 0.1):.4f}", flush=True)


def fixed_gpc(theta3: float, theta4: float, mean, likelihood, n: int, seed: int,
              n_inducing: int | None, **kw):
    """The robust GPCs' prior with every hyperparameter fixed (no LML optimisation), sparse
    with ``n_inducing`` inducing inputs above that many patches, as ``reproduce``'s map models;
    ``kw`` goes to :class:`terragp.gp.GPClassifier`."""
    from terragp.gp import GPClassifier, berczi_kernel

    return GPClassifier(kernel=berczi_kernel(theta3, theta4, theta3_bounds="fixed",
                                             theta4_bounds="fixed"),
                        mean=mean, likelihood=likelihood, optimizer=None, random_state=seed,
                        n_inducing=n_inducing if n > (n_inducing or n) else None, **kw)


def fixed_log_mean(theta: tuple[float, float]):
    """The seed-000 log mean with ``theta1, theta2`` fixed (fitted to the labels beforehand)."""
    from terragp.gp import LogMean

    return LogMean(*theta, theta1_bounds="fixed", theta2_bounds="fixed")

if __name__ == "__main__":
    main()
