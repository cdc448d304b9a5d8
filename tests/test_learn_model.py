"""Model files: plain arrays plus JSON, loaded without pickle, exported from scikit-learn."""

from __future__ import annotations

import io
import json
import warnings
from pathlib import Path

import numpy as np
import pytest
from sklearn.exceptions import ConvergenceWarning
from sklearn.neural_network import MLPRegressor

from carctl.learn.imitation import to_mlp
from carctl.learn.qlearn import HIDDEN, QL_FEATURES
from carctl.pipeline.learned.drivers import IMITATION_MODEL, QL_MODEL, shipped
from carctl.pipeline.learned.mlp import Mlp, load_model, save_model


def test_save_load_round_trip(tmp_path: Path) -> None:
    net = Mlp.create([9, *HIDDEN, 6], np.random.default_rng(4))
    npz, meta = save_model(tmp_path / "m", net, {"kind": "ql", "features": {"n": 1}})
    assert npz.suffix == ".npz" and meta.suffix == ".json"
    back, info = load_model(tmp_path / "m")
    assert info["kind"] == "ql" and info["layers"] == [9, 64, 32, 6]
    x = np.random.default_rng(5).normal(size=(20, 9))
    assert np.array_equal(back.forward(x), net.forward(x))
    assert all(np.array_equal(a, b) for a, b in zip(back.weights, net.weights, strict=True))


def test_load_refuses_pickled_arrays(tmp_path: Path) -> None:
    buf = io.BytesIO()
    np.savez(buf, w0=np.array([{"evil": 1}], dtype=object), b0=np.zeros(1))
    (tmp_path / "bad.npz").write_bytes(buf.getvalue())
    (tmp_path / "bad.json").write_text(json.dumps({"layers": [1, 1]}))
    with pytest.raises(ValueError):
        load_model(tmp_path / "bad")


def test_mismatched_metadata_is_refused(tmp_path: Path) -> None:
    save_model(tmp_path / "m", Mlp.create([3, 4, 2], np.random.default_rng(0)), {})
    meta = json.loads((tmp_path / "m.json").read_text())
    meta["layers"] = [3, 5, 2]
    (tmp_path / "m.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError):
        load_model(tmp_path / "m")


def test_sklearn_export_predicts_the_same() -> None:
    rng = np.random.default_rng(0)
    x = rng.uniform(size=(200, 5))
    y = np.column_stack((np.sin(3 * x[:, 0]), x[:, 1] * x[:, 2]))
    model = MLPRegressor(hidden_layer_sizes=(16, 8), max_iter=50, random_state=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        model.fit(x, y)
    net = to_mlp(model)
    assert np.allclose(net.forward(x), model.predict(x), atol=1e-12)


def test_shipped_models_are_small_and_described() -> None:
    for path, kind in ((IMITATION_MODEL, "imitation"), (QL_MODEL, "ql")):
        assert path.with_suffix(".npz").stat().st_size < 200_000
        net, meta = shipped(path)
        assert meta["kind"] == kind and net.sizes == meta["layers"]
        assert meta["trained_on"] == "seed-racetrack"
    net, meta = shipped(QL_MODEL)
    assert net.sizes == [9, 64, 32, 6]
    assert meta["features"] == QL_FEATURES.to_json() and meta["hold_scans"] >= 1
