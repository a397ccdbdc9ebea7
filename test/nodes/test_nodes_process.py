"""The console scripts as separate processes: refusal of bad models, a shape across processes."""

import dataclasses
import os
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from helpers_nodes import (
    Feeder,
    image_msg,
    make_executor,
    ros_context,
    script,
    spectra,
    spin_until,
    stamp_ns,
)
from helpers_onnx import build_dummy_model, dummy_points

from edgefbg_ros.nodes.infer import InferConfig

REPO = Path(__file__).resolve().parents[2]
T0 = 1_700_000_000_000_000_000


def test_shipped_infer_yaml_has_the_config_defaults():
    params = yaml.safe_load((REPO / 'config' / 'infer.yaml').read_text())['/**']['ros__parameters']
    fields = {f.name: f.default for f in dataclasses.fields(InferConfig)}
    assert set(params) == set(fields)
    for key, default in fields.items():
        assert params[key] == default, key


@pytest.mark.parametrize('kwargs, message', [
    ({'output_name': 'xyz'}, "output named 'points'"),
    ({'metrics': None}, 'edgefbg.metrics'),
    ({'bins': 100}, r'[N, 3, 125]'),
])
def test_infer_refuses_a_bad_model_at_start(tmp_path, kwargs, message):
    bad = build_dummy_model(tmp_path / 'bad.onnx', **kwargs)
    r = subprocess.run([script('infer'), '--ros-args', '-p', f'model_path:={bad}'],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode != 0
    assert message in r.stderr and 'bad.onnx' in r.stderr


def test_infer_refuses_a_missing_model(tmp_path):
    r = subprocess.run([script('infer'), '--ros-args', '-p',
                        f'model_path:={tmp_path / "none.onnx"}'],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode != 0 and 'not found' in r.stderr


@pytest.mark.slow
def test_shape_across_processes(tmp_path):
    model = build_dummy_model(tmp_path / 'dummy.onnx')
    proc = subprocess.Popen([script('infer'), '--ros-args', '-p', f'model_path:={model}'],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=dict(os.environ))
    try:
        with ros_context() as ctx:
            feeder = Feeder(ctx)
            ex = make_executor(ctx, feeder)
            assert spin_until(ex, lambda: feeder.connected() or proc.poll() is not None, 60)
            assert proc.poll() is None, proc.stdout.read()
            x = spectra(7)
            # best effort: frames sent before the reader has matched the writer, or while a
            # loaded machine starves the reader, are lost, so knock until the shape comes back
            def knock(stamp, timeout=60.0):
                deadline = time.monotonic() + timeout
                while time.monotonic() < deadline:
                    feeder.pub.publish(image_msg(x, stamp))
                    if spin_until(ex, lambda: any(stamp_ns(m.header) == stamp
                                                  for m in feeder.shapes), 0.5):
                        return True
                return False
            assert knock(T0 - 1000), 'no shape from the infer process'
            for k in range(5):
                assert knock(T0 + k * 10_000_000), f'no shape for frame {k}'
            assert stamp_ns(feeder.shapes[-1].header) == T0 + 4 * 10_000_000
            got = feeder.shapes[-1]
            assert got.header.frame_id == 'fbg_base' and len(got.poses) == 21
            pos = np.array([[p.position.x, p.position.y, p.position.z] for p in got.poses])
            np.testing.assert_allclose(pos, dummy_points(x[None])[0], atol=1e-6)
            ex.shutdown()
            feeder.destroy_node()
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=20)
    assert proc.returncode == 0, out
