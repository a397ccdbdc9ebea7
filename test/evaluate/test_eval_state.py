"""``edgefbg evaluate`` on a model with a recurrent state (docs/design.md §4).

Such a model runs each recording frame by frame in stamp order: the report's errors are those
of ``ShapeModel.predict_recordings`` over the data set's recordings (sensor, setup, session),
whatever order the samples are stored in.
"""

import numpy as np
import pytest
from helpers_data import fake_arrays
from helpers_onnx import build_dummy_model

from edgefbg_ros.cli import main
from edgefbg_ros.data.dataset.load import load_dataset, save_dataset
from edgefbg_ros.errors import ConfigError
from edgefbg_ros.evaluate.metrics import per_sample_errors
from edgefbg_ros.evaluate.predictors import predict
from edgefbg_ros.evaluate.report import load_errors
from edgefbg_ros.runtime.onnx_model import ShapeModel

MS = 1_000_000


@pytest.fixture(scope='module')
def files(tmp_path_factory):
    """A stateful dummy and 40 samples of two recordings stored interleaved, one with a gap."""
    root = tmp_path_factory.mktemp('eval_state')
    arrays = fake_arrays(40, sessions=(0,))
    session = np.tile([0, 1], 20).astype(np.int32)
    k = np.arange(40) // 2
    arrays['session'] = session
    arrays['stamp_ns'] = (arrays['stamp_ns'][0] + 10 * MS * k + 3 * MS * session
                          + 300 * MS * ((session == 0) & (k >= 12))).astype(np.int64)
    data = save_dataset(root / 'two.npz', arrays)
    return build_dummy_model(root / 'state.onnx', state=(3, 4)), data


def test_evaluate_runs_each_recording_in_stamp_order(files, tmp_path):
    model_path, data = files
    rep = tmp_path / 'rep'
    assert main(['evaluate', '--model', str(model_path), '--data', str(data), '-o',
                 str(rep)]) == 0
    ds = load_dataset(data)
    model = ShapeModel(model_path)
    want = model.predict_recordings(ds.spectra, ds.recording_keys(), ds.stamp_ns)
    tip, rmse = per_sample_errors(want[..., :3], ds.points)
    got = load_errors(rep)
    np.testing.assert_allclose(got['tip_mm'], tip, rtol=1e-5, equal_nan=True)
    np.testing.assert_allclose(got['rmse_mm'], rmse, rtol=1e-5, equal_nan=True)
    # the state was carried: each sample from zeros scores otherwise
    alone, _ = per_sample_errors(model.predict(ds.spectra), ds.points)
    assert np.nanmax(np.abs(alone - tip)) > 0.1


def test_predict_needs_the_recordings_of_a_stateful_model(files):
    model_path, data = files
    ds = load_dataset(data)
    model = ShapeModel(model_path)
    with pytest.raises(ConfigError, match='recurrent state'):
        predict(model, ds.spectra)
    got = predict(model, ds.spectra, recordings=ds.recording_keys(), stamps=ds.stamp_ns)
    np.testing.assert_allclose(
        got, model.predict_recordings(ds.spectra, ds.recording_keys(), ds.stamp_ns), atol=1e-7)
