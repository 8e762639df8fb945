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
    serial = cross_validate(ps, TINY, random_state=5, show_progress=False)
    dask = cross_validate(ps, TINY, random_state=5, show_progress=False, scheduler=client)
    assert set(serial["per_method"]) == set(METHODS)
    assert _numbers(dask) == _numbers(serial)
    for m in METHODS:  # and they are numbers: each fold chose, fitted and tested
        f = dask["per_method"][m]["folds"]
        assert len(f) == 4 and all(np.isfinite(x["roc_auc"]) for x in f)
        assert all(x["select_s"] > 0 for x in f)  # the summed grid-point fits
    assert len(dask["lml"]["gpc_height"]) == 2  # fold 0 with and without the guard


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


@needs_dask
def test_cli_train_on_a_local_cluster_writes_the_serial_model(tmp_path, capsys):
    from terragp.cli import main

    f = _synthetic(seed=3).save(tmp_path / "ps.npz")
    out = {}
    for where in ("serial", "local:2"):
        assert main(["traversability", "train", "--patches", str(f), "--out",
                     str(tmp_path / f"{where[:5]}.npz"), "--n-select", "60", "--max-train", "80",
                     "--seed", "4", "--scheduler", where, "--json"]) == 0
        out[where] = json.loads(capsys.readouterr().out)
    a, b = out["serial"], out["local:2"]
    assert a["params"] == b["params"] and a["training_data_sha256"] == b["training_data_sha256"]
