
import numpy as np
import pytest
from helpers_contract import assert_honours_contract
from helpers_onnx import build_dummy_model, dummy_points
from onnx import TensorProto

from edgefbg_ros.contract import wavelength_grid
from edgefbg_ros.runtime.onnx_model import ModelContractError, ShapeModel, resolve_providers


@pytest.fixture(scope='module')
def good(tmp_path_factory):
    return build_dummy_model(tmp_path_factory.mktemp('m') / 'good.onnx')


def test_dummy_model_honours_the_contract(good):
    assert_honours_contract('model', good)


def test_predict_matches_reference_and_batches(good):
    m = ShapeModel(good)
    x = np.random.default_rng(3).uniform(0, 40000, (7, 3, 125)).astype(np.float32)
    y = m.predict(x)
    assert y.dtype == np.float32 and y.shape == (7, 21, 3)
    np.testing.assert_allclose(y, dummy_points(x), atol=1e-6)
    one = m.predict(x[2])
    np.testing.assert_allclose(one[0], y[2], atol=1e-6)
    with pytest.raises(ValueError, match=r'\[N, 3, 125\]'):
        m.predict(np.zeros((2, 3, 124), np.float32))


def test_a_large_input_runs_in_chunks_with_the_same_result(good, monkeypatch):
    """52,800 samples in one onnxruntime call took 23 GB for the shipped CNN."""
    from edgefbg_ros.runtime import onnx_model as runtime_model
    monkeypatch.setattr(runtime_model, 'PREDICT_CHUNK', 16)
    m = ShapeModel(good)
    calls = []
    run = m.session.run
    monkeypatch.setattr(m.session, 'run', lambda *a: calls.append(len(a[1]['spectra'])) or run(*a))
    x = np.random.default_rng(4).uniform(0, 40000, (50, 3, 125)).astype(np.float32)
    y = m.predict(x)
    assert calls == [16, 16, 16, 2]
    np.testing.assert_allclose(y, dummy_points(x), atol=1e-6)


def test_metadata_and_id(good):
    m = ShapeModel(good)
    assert m.metadata['input_scaling'] == 'zscore1d'
    assert 'format_version' in m.metadata and not any(k.startswith('edgefbg.') for k in m.metadata)
    assert m.model_id.startswith('good@') and len(m.model_id) == len('good@') + 12
    assert m.providers == ['CPUExecutionProvider']


@pytest.mark.parametrize('kwargs, message', [
    ({'input_name': 'x'}, "input named 'spectra'"),
    ({'output_name': 'shape'}, "output named 'points'"),
    ({'bins': 124}, r'\[N, 3, 125\]'),
    ({'spectra': 2}, r'\[N, 3, 125\]'),
    ({'points': 20}, r'\[N, 21, 3\]'),
    ({'input_dtype': TensorProto.DOUBLE}, 'tensor\\(double\\)'),
    ({'batch': 1}, 'dynamic batch'),
    ({'metrics': None}, "'edgefbg.metrics'"),
    ({'format_version': '2'}, 'format_version'),
    ({'bins': 125, 'points': 21, 'spectra_per_sample': '4'}, 'spectra_per_sample is 4'),
    ({'wavelength_min_nm': '800'}, 'wavelength_min_nm'),
    ({'input_scaling': 'minmax'}, 'input_scaling'),
    ({'target_scaling': 'M9'}, 'target_scaling'),
    ({'architecture': '{not json'}, 'architecture is not JSON'),
])
def test_contract_violations_are_named(tmp_path, kwargs, message):
    path = build_dummy_model(tmp_path / 'bad.onnx', **kwargs)
    with pytest.raises(ModelContractError, match=message):
        ShapeModel(path)


def test_a_sigma_output_is_read_and_other_outputs_are_refused(tmp_path):
    """``points_sigma`` (§4) is the one output beside ``points``: the runtime packs it after
    each point; an output of another name, or a sigma of another shape, is refused."""
    m = ShapeModel(build_dummy_model(tmp_path / 'sigma.onnx', sigma=0.004))
    x = np.ones((2, 3, 125), np.float32)
    assert m.has_sigma and m.predict(x).shape == (2, 21, 3)
    packed = m.predict_packed(x)
    assert packed.shape == (2, 21, 4) and np.allclose(packed[..., 3], 0.004)
    np.testing.assert_array_equal(packed[..., :3], m.predict(x))
    plain = ShapeModel(build_dummy_model(tmp_path / 'plain.onnx'))
    assert not plain.has_sigma and plain.predict_packed(x).shape == (2, 21, 3)
    with pytest.raises(ModelContractError, match="optionally 'points_sigma', found"):
        ShapeModel(build_dummy_model(tmp_path / 'extra.onnx', extra_output=True))
    with pytest.raises(ModelContractError, match=r"'points_sigma' must be \[N, 21\]"):
        ShapeModel(build_dummy_model(tmp_path / 'short.onnx', sigma=-0.004))


def test_garbage_file_and_missing_file(tmp_path):
    bad = tmp_path / 'junk.onnx'
    bad.write_bytes(b'not a model')
    with pytest.raises(ModelContractError, match='not a loadable ONNX model'):
        ShapeModel(bad)
    with pytest.raises(FileNotFoundError):
        ShapeModel(tmp_path / 'nope.onnx')


def test_wavelength_check(good):
    m = ShapeModel(good)
    assert m.check_wavelengths(wavelength_grid()) is None
    assert 'bins' in m.check_wavelengths(wavelength_grid()[:-1])
    shifted = wavelength_grid() + 0.2
    assert 'nm, the model expects' in m.check_wavelengths(shifted)


def test_providers_fall_back_to_cpu():
    assert resolve_providers(None) == ['CPUExecutionProvider']
    assert resolve_providers('cuda,cpu')[-1] == 'CPUExecutionProvider'
    assert 'NoSuchExecutionProvider' not in resolve_providers(['NoSuchExecutionProvider'])
