"""A lab's mocap: markers in a world frame, a base rigid body, unlabeled markers (issue 37, 7).

The twin's markers (contract: 21 ordered, in ``fbg_base``) are moved to a world frame by a known
base pose and shuffled per frame, as a mocap system publishes them; ``edgefbg dataset build``
with the options of docs/design.md §8 must give the twin's markers back.
"""

import numpy as np
import pytest

from edgefbg_ros.cli import main as edgefbg
from edgefbg_ros.contract import (
    TOPIC_MOCAP,
    TOPIC_SHAPE,
    TOPIC_SPECTRA,
    TOPIC_WAVELENGTHS,
    TYPE_MOCAP,
    TYPE_SHAPE,
    TYPE_SPECTRA,
    TYPE_WAVELENGTHS,
)
from edgefbg_ros.data import load_dataset
from edgefbg_ros.data.bag import messages as m
from edgefbg_ros.data.bag.writer import BagWriter
from edgefbg_ros.data.dataset import mocap as mc
from edgefbg_ros.data.dataset.pairing import TYPE_BASE_POSE, dataset_from_bags
from edgefbg_ros.evaluate.recorded import recorded_shapes
from edgefbg_ros.sim.simulate import simulate_dataset

XYZ = (1.25, -0.40, 0.85)
RPY = (0.3, -0.2, 2.0)
BASE_TOPIC = '/mocap/base'
WORLD = ['--base-xyz', *map(str, XYZ), '--base-rpy', *map(str, RPY)]


def _rot(rpy):
    """Rz(yaw) Ry(pitch) Rx(roll), written out (the tf2 / static_transform_publisher RPY)."""
    r, p, y = rpy
    rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    return rz @ ry @ rx


def _world(points, xyz=XYZ, rpy=RPY):
    return points.astype(np.float64) @ _rot(rpy).T + np.asarray(xyz)


@pytest.fixture(scope='module')
def twin():
    """40 twin samples; marker 7 of frame 3, the base of frame 4 and the tip of 5 lost."""
    d = simulate_dataset('paper', sessions=1, seconds=0.4, seed=5)
    d['points'][3, 7] = d['points'][4, 0] = d['points'][5, 20] = np.nan
    return d


def _bag(path, d, frames, poses=None, shapes=False):
    """The twin's spectra with ``frames`` (world markers [K,3] each) on ``/mocap/markers``.

    ``poses``: per sample ``(xyz, rpy)`` or None on ``/mocap/base``, stamped 1 ms after the
    markers; ``shapes``: the twin's markers also as recorded ``/fbg/shape``.
    """
    pose_t = {k: m.TYPESTORE.types[f'geometry_msgs/msg/{k}']
              for k in ('Point', 'Quaternion', 'Pose', 'PoseStamped')}
    with BagWriter(path) as w:
        w.add_topic(TOPIC_WAVELENGTHS, TYPE_WAVELENGTHS)
        w.add_topic(TOPIC_SPECTRA, TYPE_SPECTRA)
        w.add_topic(TOPIC_MOCAP, TYPE_MOCAP)
        if poses is not None:
            w.add_topic(BASE_TOPIC, TYPE_BASE_POSE)
        if shapes:
            w.add_topic(TOPIC_SHAPE, TYPE_SHAPE)
        t0 = int(d['stamp_ns'][0])
        w.write(TOPIC_WAVELENGTHS, m.wavelengths_to_cdr(d['wavelengths']), t0)
        for k, t in enumerate(d['stamp_ns'].tolist()):
            w.write(TOPIC_SPECTRA, m.spectra_to_cdr(d['spectra'][k], t), t)
            w.write(TOPIC_MOCAP, m.points_to_posearray_cdr(frames[k], t, frame_id='world'), t)
            if shapes:
                w.write(TOPIC_SHAPE, m.points_to_posearray_cdr(d['points'][k], t), t)
            if poses is not None and poses[k] is not None:
                xyz, rpy = poses[k]
                q = mc.rpy_to_quaternion(rpy)
                pose = pose_t['Pose'](position=pose_t['Point'](x=xyz[0], y=xyz[1], z=xyz[2]),
                                      orientation=pose_t['Quaternion'](x=q[0], y=q[1], z=q[2],
                                                                       w=q[3]))
                msg = pose_t['PoseStamped'](header=m.header(t + 1_000_000, 'world'), pose=pose)
                w.write(BASE_TOPIC, m.serialize(msg, TYPE_BASE_POSE), t + 1_000_000)
    return path


def _unlabeled(points, rng):
    """What a mocap system publishes: the tracked markers only, in no particular order."""
    tracked = points[np.isfinite(points).all(axis=1)]
    return tracked[rng.permutation(len(tracked))]


def test_rpy_is_the_tf2_convention_and_to_base_inverts_it():
    q = mc.rpy_to_quaternion(RPY)
    p = np.random.default_rng(0).normal(size=(5, 3))
    np.testing.assert_allclose(mc.to_base(_world(p), XYZ, q), p, atol=1e-12)


def test_unlabeled_world_markers_give_the_twin_markers_back(twin, tmp_path, capsys):
    rng = np.random.default_rng(1)
    frames = [_unlabeled(_world(p), rng) for p in twin['points']]
    bag = _bag(tmp_path / 'lab', twin, frames, shapes=True)
    out = tmp_path / 'd.npz'
    assert edgefbg(['dataset', 'build', str(bag), '-o', str(out), '--unlabeled', *WORLD]) == 0
    assert 'refused' not in capsys.readouterr().out
    ds = load_dataset(out)
    assert len(ds) == len(twin['points'])
    lost = np.isnan(twin['points'])
    np.testing.assert_array_equal(np.isnan(ds.points), lost)      # NaN at the lost indices
    assert lost[3, 7].all() and lost[4, 0].all() and lost[5, 20].all()
    np.testing.assert_allclose(ds.points[~lost], twin['points'][~lost], rtol=0, atol=1e-6)
    assert ds.meta['pairing']['mocap']['unlabeled'] is True
    # evaluate --recorded pairs the markers through the same function
    opts = mc.MocapOptions(base_xyz=XYZ, base_rpy=RPY, unlabeled=True)
    pred, truth, _ = recorded_shapes(bag, mocap=opts)
    np.testing.assert_allclose(truth, pred, rtol=0, atol=1e-6)


def test_swapped_or_off_fiber_markers_are_refused_and_counted(twin, tmp_path, capsys):
    world = [_world(p) for p in twin['points']]
    world[8][[4, 14]] = world[8][[14, 4]]                         # labeled: a far swap
    out = tmp_path / 'd.npz'
    bag = _bag(tmp_path / 'labeled', twin, world)
    assert edgefbg(['dataset', 'build', str(bag), '-o', str(out), *WORLD]) == 0
    text = capsys.readouterr().out
    assert 'mocap: 1 of 40 frames refused: 1 marker_spacing (markers off the 15 mm' in text
    assert 39 == len(load_dataset(out))
    # unlabeled: a marker off the fiber, a ghost too many, a ghost beside a marker
    rng = np.random.default_rng(2)
    pts = twin['points'].astype(np.float64).copy()
    ghost = pts[10].copy()
    ghost[9] += (0.0, 0.0, 0.05)
    extra = np.vstack([pts[11], [[0.1, 0.1, 0.1]]])
    beside = pts[12].copy()
    beside[12] = beside[10] + (0.0, 0.002, 0.0)
    frames = [_unlabeled(_world(p), rng) for p in pts]
    frames[10], frames[11], frames[12] = (_unlabeled(_world(p), rng)
                                          for p in (ghost, extra, beside))
    arrays, report = dataset_from_bags(_bag(tmp_path / 'ghosts', twin, frames),
                                       mocap=mc.MocapOptions(XYZ, RPY, unlabeled=True))
    assert {k: v for k, v in report.dropped.items() if k in mc.REFUSALS} == {
        'marker_spacing': 1, 'markers_extra': 1, 'markers_ambiguous': 1}
    assert len(arrays['points']) == 37
    assert 'mocap: 3 of 40 frames refused: 1 marker_spacing' in report.summary()


def test_a_fold_is_ambiguous_and_a_wrong_base_pose_is_caught():
    s = np.arange(21) * mc.MARKER_SPACING_M
    hairpin = np.stack([np.where(s < 0.15, s, 0.3 - s), np.where(s < 0.15, 0, 0.01), 0 * s], 1)
    assert mc.order_unlabeled(hairpin)[1] == 'markers_ambiguous'
    straight = np.stack([s, 0 * s, 0 * s], 1)
    assert mc.check_spacing(straight) is None
    assert mc.check_spacing(straight + (0.01, 0, 0)) == 'marker_spacing'
    assert mc.order_unlabeled(straight + (0.007, 0, 0))[1] == 'marker_spacing'


def test_a_base_pose_topic_works_like_the_fixed_transform(twin, tmp_path, capsys):
    n = len(twin['points'])
    poses = [(np.add(XYZ, (1e-3 * k, -2e-3 * k, 0)), np.add(RPY, (0, 0.01 * k, -0.02 * k)))
             for k in range(n)]
    rng = np.random.default_rng(3)
    frames = [_unlabeled(_world(p, *poses[k]), rng) for k, p in enumerate(twin['points'])]
    poses[6] = None                                               # the base body lost once
    bag = _bag(tmp_path / 'body', twin, frames, poses=poses)
    out = tmp_path / 'd.npz'
    assert edgefbg(['dataset', 'build', str(bag), '-o', str(out), '--unlabeled',
                    '--base-pose-topic', BASE_TOPIC]) == 0
    assert '1 of 40 frames refused: 1 no_base_pose' in capsys.readouterr().out
    ds = load_dataset(out)
    keep = np.arange(n) != 6
    np.testing.assert_array_equal(ds.stamp_ns, twin['stamp_ns'][keep])
    lost = np.isnan(twin['points'][keep])
    np.testing.assert_array_equal(np.isnan(ds.points), lost)
    np.testing.assert_allclose(ds.points[~lost], twin['points'][keep][~lost], rtol=0, atol=1e-6)
    assert edgefbg(['dataset', 'build', str(bag), '-o', str(out), '--base-pose-topic',
                    BASE_TOPIC, '--base-xyz', '0', '0', '0']) == 2
    assert 'not both' in capsys.readouterr().err
