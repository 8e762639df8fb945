"""Dask scale-out (issue 12 item 5): the traversability protocol and the grid search give the
serial numbers on a cluster; schedulers are checked at the edge.

The cluster tests use an in-process LocalCluster (two workers of one thread) and one CLI run on
a LocalCluster of two worker processes; they skip where dask.distributed is not installed
(``pip install terragp[dask]``; the ``test`` extra has it).
"""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from terragp._scheduler import (
    DASK_MISSING,
    TaskRunner,
    check_scheduler,
    task_runner,
)
from terragp.errors import InputError
from terragp.evaluation import ExperimentConfig, cross_validate
from terragp.terrain import PatchSet, gestalt_features
from terragp.terrain.classifiers import METHODS
from terragp.terrain.gestalt import cell_centres
from terragp.terrain.selection import select_hyperparameters

try:
    import distributed
except ImportError:  # pragma: no cover - the test extra installs it
    distributed = None

needs_dask = pytest.mark.skipif(distributed is None, reason="dask.distributed is not installed "
                                "(pip install 'terragp[dask]')")

TINY = ExperimentConfig(
    n_folds=4, max_train=80, n_select=60,
    gpc_grid={"theta1": [1.0], "theta2": [0.3], "theta3": [3.0, 30.0], "theta4": [1.0, 3.0]},
    svm_grid={"C": [1.0, 10.0], "gamma_factor": [1.0]},
    heuristic_quantiles=(0.9, 0.97), lml_folds=1, lml_maxiter=3)


def _synthetic(n=160, n_pos=30, seed=0) -> PatchSet:
    rng = np.random.default_rng(seed)
    u, _ = cell_centres(5, 0.25)
    H = rng.normal(0, 0.02, (n, 25))
    H[:n_pos] += rng.uniform(0.2, 0.9, n_pos)[:, None] * u[None, :]
    H[n_pos:n_pos + 10] += 0.4 * u[None, :]  # traversable-labelled steep ones: ties, noise
    y = np.zeros(n, dtype=bool)
    y[:n_pos] = True
    z = np.zeros(n)
    return PatchSet(H, gestalt_features(H), y, np.arange(n, dtype=np.int64), np.zeros((n, 3)), z,
                    y.astype(np.int8), np.where(y, 0, -1), z, np.full(n, 100),
                    y.astype(np.int8))


def _numbers(cv: dict) -> str:
    """Everything the protocol reports but its times, as JSON text (NaN compares equal)."""
    def strip(o):
        if isinstance(o, dict):
            return {k: strip(v) for k, v in o.items() if not k.endswith("_s")}
        if isinstance(o, list | tuple):
            return [strip(v) for v in o]
        if isinstance(o, np.ndarray):
            return o.tolist()
        return o
    return json.dumps(strip(cv))


@pytest.fixture(scope="module")
def client():
    if distributed is None:
        pytest.skip("dask.distributed is not installed (pip install 'terragp[dask]')")
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                       dashboard_address=None)
    c = distributed.Client(cluster)
    yield c
    c.close()
    cluster.close()


def test_scheduler_forms_and_refusals():
    assert check_scheduler(None) is None and check_scheduler("serial") is None
    runner = TaskRunner()
    assert check_scheduler(runner) is runner
    if distributed is not None:
        assert check_scheduler("local") == "local:2"
        assert check_scheduler("local:3") == "local:3"
        assert check_scheduler("tcp://10.1.2.3:8786") == "tcp://10.1.2.3:8786"
        assert check_scheduler("tcp://node-7.lab:8786") == "tcp://node-7.lab:8786"
    for bad, why in [("local:0", "1 to 256 workers"), ("udp://h:1", "unknown scheduler"),
                     ("tcp://h", "unknown scheduler"), ("tcp://h:70000", "not in 1..65535"),
                     ("dask", "unknown scheduler")]:
        with pytest.raises(InputError, match=why):
            check_scheduler(bad)
    with pytest.raises(InputError, match="must be None"):
        check_scheduler(3)


def test_without_dask_a_cluster_is_refused_and_serial_runs(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed fails
    with pytest.raises(InputError, match="pip install 'terragp\\[dask\\]'"):
        check_scheduler("local")
    with pytest.raises(InputError) as e:
        check_scheduler("tcp://127.0.0.1:8786")
    assert str(e.value) == DASK_MISSING
    with task_runner("serial") as run:
        assert run.map(divmod, [(7, 2), (9, 4)]) == [(3, 1), (2, 1)]


def _blas_threads(*, scale: float) -> int:
    from threadpoolctl import threadpool_info

    n = [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]
    return int(scale * max(n, default=1))


def test_serial_runner_keeps_order_shares_and_caps_blas():
    with task_runner(None, blas_threads=1) as run:
        assert not run.parallel and run.description == "serial"
        assert run.map(pow, [(2, 3), (3, 2), (5, 0)]) == [8, 9, 1]
        assert run.map(_blas_threads, [()] * 2, shared={"scale": 1.0}) == [1, 1]


def test_an_unanswered_scheduler_is_one_clear_error():
    if distributed is None:
        pytest.skip("dask.distributed is not installed (pip install 'terragp[dask]')")
    with pytest.raises(InputError, match="no Dask scheduler answered at tcp://127.0.0.1:9"), \
            task_runner("tcp://127.0.0.1:9", timeout_s=1.0):
        pass


@needs_dask
def test_cluster_runner_keeps_order_and_caps_blas(client):
    with task_runner(client) as run:
        assert run.parallel
        assert run.map(pow, [(i, 2) for i in range(20)]) == [i * i for i in range(20)]
        assert set(run.map(_blas_threads, [()] * 4, shared={"scale": 1.0})) == {1}
        with pytest.raises(ZeroDivisionError):  # a task's exception reaches the caller
            run.map(divmod, [(1, 1), (1, 0)])


@needs_dask
def test_cross_validation_on_a_cluster_gives_the_serial_numbers(client):
    ps = _synthetic()
    turned = np.stack([ps.heights, ps.heights[:, ::-1]])  # the patches at two headings
    turned[1, :4] = np.nan  # incomplete when turned
    ps = PatchSet(**{**ps.__dict__, "heights_at_headings": turned})
    serial = cross_validate(ps, TINY, random_state=5, show_progress=False)
    dask = cross_validate(ps, TINY, random_state=5, show_progress=False, scheduler=client)
    assert set(serial["per_method"]) == set(METHODS)
    assert _numbers(dask) == _numbers(serial)
    for m in METHODS:  # and they are numbers: each fold chose, fitted and tested
        f = dask["per_method"][m]["folds"]
        assert len(f) == 4 and all(np.isfinite(x["roc_auc"]) for x in f)
        assert all(x["select_s"] > 0 for x in f)  # the summed grid-point fits
    assert len(dask["lml"]["gpc_height"]) == 2  # fold 0 with and without the guard
    assert all(dask["per_method"][m]["p_headings"].shape == (2, len(ps)) for m in METHODS)


@needs_dask
@pytest.mark.parametrize("method", ["gpc_height", "gpc_gestalt_robust", "heuristic_gestalt"])
def test_grid_search_on_a_cluster_chooses_as_serial(client, method):
    ps = _synthetic(seed=2)
    X = ps.features("height" if method == "gpc_height" else "gestalt")
    a = select_hyperparameters(method, X, ps.y, random_state=1, n_select=60, cfg=TINY)
    b = select_hyperparameters(method, X, ps.y, random_state=1, n_select=60, cfg=TINY,
                               scheduler=client)
    assert json.dumps(a) == json.dumps(b)


def test_cli_refuses_a_bad_scheduler_in_one_line(tmp_path, capsys):
    from terragp.cli import main

    with pytest.raises(SystemExit) as e:
        main(["traversability", "train", "--patches", str(tmp_path / "p.npz"), "--out",
              str(tmp_path / "m.npz"), "--scheduler", "udp://x:1"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown scheduler 'udp://x:1'" in err[0]
    assert not (tmp_path / "m.npz").exists()


def _plain_bags(tmp_path):
    """Two demonstration bags of the plain rosbags writer (tests/terrain/plain_demo.py): the
    same drive, so each gives the same patches."""
    import importlib.util
    import shutil
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "_terragp_plain_demo_sched", Path(__file__).parents[1] / "terrain" / "plain_demo.py")
    plain_demo = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(plain_demo)
    a = plain_demo.write_plain_demonstration(tmp_path / "a", "mcap")
    b = tmp_path / "b"
    shutil.copytree(a, b)
    return a, b


def test_multi_bag_training_refusals(tmp_path):
    from terragp.terrain.multi_bag import train_traversability_from_bags

    with pytest.raises(InputError, match="no bag to train on"):
        train_traversability_from_bags([], tmp_path / "m.npz")
    (tmp_path / "a").mkdir()
    with pytest.raises(InputError, match="is given twice"):
        train_traversability_from_bags([tmp_path / "a", str(tmp_path / "." / "a")],
                                       tmp_path / "m.npz")
    assert not (tmp_path / "m.npz").exists()


@needs_dask
def test_multi_bag_training_on_a_cluster_fits_the_serial_model(tmp_path, client):
    """Several bags: one task per bag's patches; the model is what the serial pipeline fits on
    the bags' patches in the order given."""
    from terragp.config import Config
    from terragp.terrain.model import load_traversability_model
    from terragp.terrain.multi_bag import (
        bag_patch_set,
        concatenate_patch_sets,
        train_traversability_from_bags,
    )
    from terragp.terrain.training import fit_traversability

    a, b = _plain_bags(tmp_path)
    got = train_traversability_from_bags([a, b], tmp_path / "m.npz", method="svm_gestalt",
                                         n_select=60, max_train=200, random_state=4,
                                         scheduler=client)
    one, _ = bag_patch_set(str(a), config=Config())  # b is a copy of a: the same patches
    ps = concatenate_patch_sets([one, one])
    fit = fit_traversability(ps.gestalt, ps.y, "svm_gestalt", max_train=200, n_select=60,
                             random_state=4)
    assert [x["n_patches"] for x in got["bags"]] == [len(one)] * 2 == [233, 233]
    assert got["n_patches"] == 466 and got["n_untraversable"] == 94
    assert got["params"] == fit.params and got["n_train"] == fit.train_index.size
    tm = load_traversability_model(tmp_path / "m.npz")
    assert tm.header["meta"]["training"]["source"] == "bags"
    assert [x["bag"] for x in tm.header["meta"]["training"]["bags"]] == [str(a), str(b)]
    X = ps.gestalt[fit.train_index]
    np.testing.assert_array_equal(tm.classifier.predict_proba(X),
                                  fit.classifier.predict_proba(X))


@needs_dask
def test_cli_train_on_a_local_cluster_of_processes(tmp_path, capsys):
    """--scheduler local:1: a worker process of its own runs the grid search's task (the task
    function travels by name and the data by pickle); the model is the serial one."""
    from terragp.cli import main

    f = _synthetic(seed=3).save(tmp_path / "ps.npz")
    out = {}
    for where in ("serial", "local:1"):
        assert main(["traversability", "train", "--patches", str(f), "--out",
                     str(tmp_path / f"{where[:5]}.npz"), "--method", "heuristic_gestalt",
                     "--n-select", "60", "--seed", "4", "--scheduler", where, "--json"]) == 0
        out[where] = json.loads(capsys.readouterr().out)
    a, b = out["serial"], out["local:1"]
    assert a["params"] == b["params"] and a["training_data_sha256"] == b["training_data_sha256"]
