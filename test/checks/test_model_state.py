"""`edgefbg check model` and the node's load on a model with a recurrent state (§4, §9).

Inputs ``state_<name>`` fed back from ``state_<name>_out``, listed in ``edgefbg.state``: a good
one passes both checkers (ours and the shared referee); each broken one is refused with a
line that names what is wrong, by the check and by `ShapeModel` alike.
"""

import json

import numpy as np
import onnx
import pytest
from helpers_contract import assert_honours_contract
from helpers_onnx import build_dummy_model
from onnx import helper

from edgefbg_ros.checks.files import check
from edgefbg_ros.checks.model_file import declared_states, io_violations
from edgefbg_ros.cli import main as edgefbg
from edgefbg_ros.runtime.onnx_model import ModelContractError, ShapeModel


@pytest.fixture(scope='module')
def good(tmp_path_factory):
    return build_dummy_model(tmp_path_factory.mktemp('state') / 'good.onnx', state=(4, 6))


def test_a_good_state_model_honours_both_checkers(good, tmp_path):
    assert_honours_contract('model', good)
    with_sigma = build_dummy_model(tmp_path / 'sigma.onnx', state=(2, 3), sigma=0.01)
    assert_honours_contract('model', with_sigma)
    assert ShapeModel(with_sigma).is_stateful


def _broken_at_run(path, good):
    """The good file whose state output has a NaN in it whatever the input (it still loads)."""
    model = onnx.load(good)
    for node in model.graph.node:
        node.output[:] = ['sp0' if o == 'state_past_out' else o for o in node.output]
    model.graph.initializer.append(onnx.numpy_helper.from_array(np.array(np.nan, np.float32),
                                                                'nan'))
    model.graph.node.append(helper.make_node('Mul', ['sp0', 'nan'], ['state_past_out']))
    onnx.save(model, path)
    return path


@pytest.mark.parametrize('kwargs, message', [
    ({'state_fault': 'shape'}, "state output 'state_past_out' is ['N', 5, 6], its input "
                               "'state_past' ['N', 4, 6]"),
    ({'state_fault': 'unlisted'}, "recurrent states listed in edgefbg.state, found "
                                  "['state_past']"),
    ({'state_fault': 'no_output'}, "state input 'state_past' has no output 'state_past_out'"),
    ({'reset_after_ms': 0.0}, 'reset_after_ms must be a positive number'),
    ({'reset_after_ms': 'soon'}, "reset_after_ms must be a positive number of milliseconds, "
                                 "found 'soon'"),
])
def test_a_broken_state_model_is_refused_naming_the_problem(tmp_path, kwargs, message):
    path = build_dummy_model(tmp_path / 'bad.onnx', state=(4, 6), **kwargs)
    problems = check('model', path)
    assert any(message in p for p in problems), problems
    with pytest.raises(ModelContractError) as err:
        ShapeModel(path)
    assert message in str(err.value)


def test_the_probe_runs_the_state_it_gave(good, tmp_path):
    """The check runs a state model from zero states, then on its own state: a non-finite
    state is named."""
    problems = check('model', _broken_at_run(tmp_path / 'nan.onnx', good))
    assert problems == ["a batch of 4 constant spectra from zero states gives a non-finite "
                        "'state_past_out'"]


def test_the_cli_prints_the_violation(tmp_path, capsys):
    path = build_dummy_model(tmp_path / 'bad.onnx', state=(4, 6), state_fault='no_output')
    assert edgefbg(['check', 'model', str(path)]) == 1
    out = capsys.readouterr().out
    assert "VIOLATION  " in out and "no output 'state_past_out'" in out


@pytest.mark.parametrize('value, message', [
    ('{"name": "state_past"}', 'must be a JSON list'),
    ('[1]', 'entry 1 is not'),
    ('[{"name": "past", "reset_after_ms": 5}]', "a state's name starts with 'state_'"),
    ('[{"name": "state_a", "reset_after_ms": 5}, {"name": "state_a", "reset_after_ms": 5}]',
     "lists 'state_a' twice"),
    ('[{"name": "state_a", "reset_after_ms": true}]', 'found True'),
    ('[{"name": "state_a"', 'not JSON'),
])
def test_the_state_list_is_read_by_the_contract(value, message):
    states, problems = declared_states({'edgefbg.state': value})
    assert any(message in p for p in problems), problems
    good = json.dumps([{'name': 'state_a', 'reset_after_ms': 20},
                       {'name': 'state_b', 'reset_after_ms': 7.5}])
    assert declared_states({'edgefbg.state': good}) == ({'state_a': 20.0, 'state_b': 7.5}, [])
    assert declared_states({}) == ({}, [])


class Arg:
    def __init__(self, name, shape, type_='tensor(float)'):
        self.name, self.shape, self.type = name, shape, type_


def test_a_state_needs_a_dynamic_batch_and_fixed_dims_after_it():
    meta = {'edgefbg.state': json.dumps([{'name': 'state_h', 'reset_after_ms': 20}])}
    spectra, points = Arg('spectra', ['N', 3, 125]), Arg('points', ['N', 21, 3])
    ok = io_violations([spectra, Arg('state_h', ['N', 8])],
                       [points, Arg('state_h_out', ['N', 8])], meta)
    assert ok == []
    for shape in (['N', 'K'], [1, 8], ['N']):
        bad = io_violations([spectra, Arg('state_h', shape)],
                            [points, Arg('state_h_out', shape)], meta)
        assert any('fixed dimensions after it' in p for p in bad), bad
    typed = io_violations([spectra, Arg('state_h', ['N', 8], 'tensor(double)')],
                          [points, Arg('state_h_out', ['N', 8])], meta)
    assert typed == ["state 'state_h' must be tensor(float) (float32), found tensor(double)"]
    # a state output nobody listed is an output the contract does not have
    extra = io_violations([spectra], [points, Arg('state_h_out', ['N', 8])])
    assert any('outputs are' in p for p in extra), extra
