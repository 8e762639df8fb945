"""Model files: round trip, and every damaged or foreign file is a clear ModelFileError."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from terragp import __version__
from terragp.errors import ModelFileError, OutputExistsError
from terragp.io import hash_training_data, load_model, read_model_header, save_model
from terragp.io.model_files import FORMAT_VERSION, HEADER_KEY

RNG = np.random.default_rng(3)
X = RNG.normal(size=(20, 25))
y = (RNG.random(20) > 0.5).astype(np.int64)
ARRAYS = {"X_train": X, "y_train": y, "L": np.tril(RNG.normal(size=(20, 20))),
          "classes": np.array(["traversable", "untraversable"])}
META = {"estimator": "GPClassifier", "kernel": {"name": "berczi", "theta3": 1.0, "theta4": 0.5},
        "mean": {"name": "LogMean", "theta1": 1.0, "theta2": 2.0}, "bounds": (1e-5, 1e5),
        "n_iter": np.int64(7)}
SPEC = {"grid_cells": 5, "cell_size_m": 0.25, "frame": "base_link"}


def _save(path: Path, **kw) -> Path:
    return save_model(path, "traversability", ARRAYS, META, feature_spec=SPEC,
                      training_data_sha256=hash_training_data(X, y), **kw)


def _rewrite(path: Path, header_edit=None, array_edit=None) -> None:
    """Rewrite a model file's members (as an attacker or a bug would), keeping valid ZIP CRCs."""
    with np.load(path, allow_pickle=False) as z:
        members = {n: z[n] for n in z.files}
    header = json.loads(bytes(members[HEADER_KEY]).decode())
    if header_edit:
        header_edit(header)
    if array_edit:
        array_edit(members)
    members[HEADER_KEY] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    with open(path, "wb") as fh:
        np.savez(fh, **members)


def test_round_trip(tmp_path):
    path = _save(tmp_path / "model.npz")
    arrays, meta = load_model(path, expected_kind="traversability")
    assert set(arrays) == set(ARRAYS)
    for k, v in ARRAYS.items():
        np.testing.assert_array_equal(arrays[k], v)
        assert arrays[k].dtype == v.dtype
    assert meta == {**META, "bounds": [1e-5, 1e5], "n_iter": 7}  # tuples -> lists, np -> int
    head = read_model_header(path)
    assert head["format"] == "terragp-model" and head["format_version"] == FORMAT_VERSION
    assert head["terragp_version"] == __version__ and head["kind"] == "traversability"
    assert head["feature_spec"] == SPEC
    assert head["training_data_sha256"] == hash_training_data(X, y)
    assert head["arrays"]["X_train"] == {"dtype": "<f8", "shape": [20, 25]}
    assert len(head["checksum_sha256"]) == 64


def test_any_kind_without_expectation(tmp_path):
    save_model(tmp_path / "m.npz", "motion", {"w": np.ones(3)}, {})
    arrays, meta = load_model(tmp_path / "m.npz")
    assert meta == {} and arrays["w"].tolist() == [1, 1, 1]


def test_refuses_to_overwrite(tmp_path):
    path = _save(tmp_path / "model.npz")
    before = path.read_bytes()
    with pytest.raises(OutputExistsError, match="already exists; pass --force"):
        _save(path)
    assert path.read_bytes() == before
    _save(path, force=True)
    load_model(path, "traversability")
    assert [p.name for p in tmp_path.iterdir()] == ["model.npz"]  # no temporary files left


def test_wrong_kind(tmp_path):
    path = save_model(tmp_path / "motion.npz", "motion", {"w": np.ones(2)}, {})
    with pytest.raises(ModelFileError, match=r"is a 'motion' model, but a 'traversability' model "
                                             r"is needed.*terragp traversability train"):
        load_model(path, expected_kind="traversability")


def test_unknown_version(tmp_path):
    path = _save(tmp_path / "model.npz")

    def bump(h):
        h["format_version"] = 99
    _rewrite(path, header_edit=bump)
    with pytest.raises(ModelFileError, match=r"format version 99 .* reads version 1 only"):
        load_model(path, "traversability")


@pytest.mark.parametrize("fraction", [0.0, 0.3, 0.9, 0.999])
def test_truncated(tmp_path, fraction):
    path = _save(tmp_path / "model.npz")
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * fraction)])
    with pytest.raises(ModelFileError, match="truncated"):
        load_model(path, "traversability")


def test_altered_byte_anywhere_in_array_data(tmp_path):
    path = _save(tmp_path / "model.npz")
    data = bytearray(path.read_bytes())
    # flip one byte inside X_train's stored bytes (found by its .npy member offset)
    with zipfile.ZipFile(io.BytesIO(bytes(data))) as zf:
        info = zf.getinfo("X_train.npy")
    start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra) + 200
    data[start] ^= 0x01
    path.write_bytes(bytes(data))
    with pytest.raises(ModelFileError, match="altered|damaged"):
        load_model(path, "traversability")


def test_altered_array_with_valid_zip(tmp_path):
    path = _save(tmp_path / "model.npz")

    def edit(members):
        members["X_train"] = members["X_train"] + 1e-9
    _rewrite(path, array_edit=edit)
    with pytest.raises(ModelFileError, match="checksum mismatch; the model file was altered"):
        load_model(path, "traversability")


def test_altered_meta_with_valid_zip(tmp_path):
    path = _save(tmp_path / "model.npz")

    def edit(h):
        h["meta"]["kernel"]["theta3"] = 10.0
    _rewrite(path, header_edit=edit)
    with pytest.raises(ModelFileError, match="checksum mismatch"):
        load_model(path, "traversability")


def test_added_or_removed_array(tmp_path):
    path = _save(tmp_path / "model.npz")

    def edit(members):
        members["extra"] = np.zeros(2)
    _rewrite(path, array_edit=edit)
    with pytest.raises(ModelFileError, match="do not match its header"):
        load_model(path)


def test_not_a_model_file(tmp_path):
    (tmp_path / "notes.npz").write_text("hello")
    with pytest.raises(ModelFileError, match="not a terragp model file"):
        load_model(tmp_path / "notes.npz")
    np.savez(tmp_path / "plain.npz", a=np.ones(3))
    with pytest.raises(ModelFileError, match=r"an .npz but not a terragp model file .*members: a"):
        load_model(tmp_path / "plain.npz")
    with pytest.raises(ModelFileError, match="not found"):
        load_model(tmp_path / "missing.npz")


def test_pickled_member_is_refused(tmp_path):
    # a file with an object array inside (what pickle-based formats produce) must not load
    path = _save(tmp_path / "model.npz")

    def edit(members):
        members["X_train"] = np.array([{"evil": 1}], dtype=object)
    with np.load(path, allow_pickle=False) as z:
        members = {n: z[n] for n in z.files}
    edit(members)
    with open(path, "wb") as fh:
        np.savez(fh, **members)  # numpy pickles the object array
    with pytest.raises(ModelFileError, match="damaged"):
        load_model(path)


def test_save_refuses_object_arrays_and_bad_meta(tmp_path):
    with pytest.raises(TypeError, match="object arrays would need pickle"):
        save_model(tmp_path / "m.npz", "x", {"a": np.array([object()])}, {})
    with pytest.raises(TypeError, match="meta must hold only JSON values"):
        save_model(tmp_path / "m.npz", "x", {}, {"arr": np.ones(3)})
    with pytest.raises(TypeError, match="non-string key 1"):
        save_model(tmp_path / "m.npz", "x", {}, {"classes": {1: "a"}})
    with pytest.raises(ValueError, match="array name '__x' is not allowed"):
        save_model(tmp_path / "m.npz", "x", {"__x": np.ones(1)}, {})
    with pytest.raises(ValueError, match="kind must be a non-empty string"):
        save_model(tmp_path / "m.npz", "", {}, {})
    assert not (tmp_path / "m.npz").exists()


def test_pickle_is_never_used(tmp_path, monkeypatch):
    import pickle

    def boom(*a, **k):
        raise AssertionError("pickle was used")
    monkeypatch.setattr(pickle, "dumps", boom)
    monkeypatch.setattr(pickle, "dump", boom)
    monkeypatch.setattr(pickle, "loads", boom)
    monkeypatch.setattr(pickle, "load", boom)
    seen = []
    real_load = np.load

    def spy(*a, **k):
        seen.append(k.get("allow_pickle"))
        return real_load(*a, **k)
    monkeypatch.setattr(np, "load", spy)
    path = _save(tmp_path / "model.npz")
    load_model(path, "traversability")
    read_model_header(path)
    assert seen and all(v is False for v in seen)
    src = (Path(__file__).parents[2] / "src/terragp/io/model_files.py").read_text()
    assert "import pickle" not in src and "joblib" not in src


def test_training_hash_is_sensitive():
    assert hash_training_data(X, y) != hash_training_data(X, 1 - y)
    assert hash_training_data(X, y) != hash_training_data(X.astype(np.float32), y)
    assert hash_training_data(X, y) == hash_training_data(X.copy(), y.copy())


def test_fitted_gp_classifier_round_trip(tmp_path):
    """The GP core's (arrays, meta) state survives a model file unchanged."""
    from terragp.gp import GPClassifier
    from terragp.gp.kernels import berczi_kernel
    from terragp.gp.means import LogMean
    from terragp.gp.serialize import estimator_from_state, estimator_to_state

    rng = np.random.default_rng(0)
    Xg = rng.normal(size=(30, 25))
    yg = (np.linalg.norm(Xg, axis=1) > 5).astype(int)
    clf = GPClassifier(kernel=berczi_kernel(theta3=1.0, theta4=1.0),
                       mean=LogMean(theta1=1.0, theta2=1.0), optimizer=None).fit(Xg, yg)
    arrays, meta = estimator_to_state(clf)
    save_model(tmp_path / "gpc.npz", "traversability", arrays, meta,
               training_data_sha256=hash_training_data(Xg, yg))
    arrays2, meta2 = load_model(tmp_path / "gpc.npz", "traversability")
    assert meta2 == meta
    clf2 = estimator_from_state(arrays2, meta2)
    np.testing.assert_allclose(clf2.predict_proba(Xg), clf.predict_proba(Xg), rtol=0, atol=1e-10)
