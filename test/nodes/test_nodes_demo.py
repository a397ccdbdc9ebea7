import json

import pytest
from helpers_contract import assert_honours_contract
from helpers_onnx import build_dummy_model

from edgefbg_ros.cli import _build_parser, demo
from edgefbg_ros.data.bag.messages import posearray_cdr_to_points
from edgefbg_ros.data.bag.reader import read_messages


@pytest.mark.slow
def test_demo_runs_and_writes_bag_png_summary(tmp_path):
    pytest.importorskip('edgefbg_ros.sim.live')
    model = build_dummy_model(tmp_path / 'm.onnx')
    args = _build_parser('demo').parse_args(['demo', '--seconds', '1.5', '-o',
                                             str(tmp_path / 'out'), '--model', str(model)])
    assert demo.run(args) == 0
    out = tmp_path / 'out'
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['shapes'] > 50 and summary['dummy_model'] is False
    # best-effort spectra may be lost on the way under load (counted); nothing after that is
    assert summary['lost_in_transport'] == summary['triplets_sent'] - summary['received'] >= 0
    assert summary['published'] + summary['rejected'] + summary['dropped'] + \
        summary['model_call_failed'] == summary['received']
    assert summary['shapes'] == summary['published']
    assert (out / 'last_shape.png').stat().st_size > 10_000
    shapes, mocap = {}, {}
    for topic, _, _, raw in read_messages(out / 'bag', ['/fbg/shape', '/mocap/markers']):
        pts, stamp = posearray_cdr_to_points(raw)
        (shapes if topic == '/fbg/shape' else mocap)[stamp] = pts
    assert len(shapes) == summary['shapes'] and set(shapes) <= set(mocap)
    assert_honours_contract('bag', out / 'bag')


def test_demo_falls_back_to_a_labelled_dummy(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(demo, 'SHIPPED_MODEL', 'models/not_there.onnx')
    path, dummy = demo.resolve_model('', tmp_path)
    assert dummy and path.is_file()
    assert 'UNTRAINED' in capsys.readouterr().err
