"""CI replay: every bag in bags/ → player → the real inference node → a subscriber.

For each bag: every ``/fbg/spectra`` message yields exactly one ``/fbg/shape`` with the same
stamp; the median tip error against the bag's ``/mocap/markers`` is below the threshold
derived from the shipped model's card (see :func:`tip_threshold_mm`; bags of another motion
than the card's test population, :func:`other_motion`, are held to the pooled mean shape);
``edgefbg evaluate``
run offline on the same bag gives the same metrics; and a live bag recorded with the same
model holds the shapes the replay reproduces. The shipped model of the recent past replays the
first calibration bag too: one shape per spectrum, the metrics ``edgefbg evaluate`` gets by
stepping its state offline (its accuracy is held to no bag rule: bags/README.md).

The node takes ``/fbg/spectra`` reliable (its default is best effort, sensor data) with a
reader history and a pending queue that hold a whole bag (:data:`HOLD`), so that "one shape
per spectrum" tests the pipeline, not the machine's load: reliable delivery only guarantees a
sample reaches the reader's keep-last history, and a node starved of CPU for longer than that
history lasts loses the oldest samples there, unseen by the node. With depth 200 this lost
149 of 400 spectra of the first bag in 1 of 5 runs under two CPU hogs (the node's executor
took its first message 3 s after the player started). The player waits for the node's
subscriptions (graph counts) and for the node to say in ``/diagnostics`` that its reader has
matched the player (``wait_for_matched``: DDS matches the two ends separately, and a volatile
reader that matches late loses the first spectra), not for a time; the markers the shapes are
scored against are read from the bag.

In a checkout without the shipped model (``contract.SHIPPED_MODEL``) the dummy model of
``helpers_onnx`` stands in: counts, stamps and offline/live agreement are checked, accuracy is
skipped.
"""

import collections
import functools
import json
import signal

import numpy as np
import pytest
from helpers_contract import assert_honours_contract
from helpers_nodes import make_executor, ros_context
from helpers_onnx import build_dummy_model
from helpers_recorder import (
    REPO,
    Collector,
    process_report,
    start,
    stop,
    wait_for,
)

from edgefbg_ros.cli import main as cli
from edgefbg_ros.contract import (
    SHIPPED_MODEL,
    TOPIC_DIAGNOSTICS,
    TOPIC_MOCAP,
    TOPIC_SHAPE,
    TOPIC_SPECTRA,
    TOPIC_TIP,
    TYPE_DIAGNOSTICS,
    TYPE_SHAPE,
    TYPE_TIP,
)
from edgefbg_ros.data.bag import messages as m
from edgefbg_ros.data.bag.reader import bag_topics, read_messages, read_metadata
from edgefbg_ros.evaluate.metrics import shape_metrics
from edgefbg_ros.runtime.onnx_model import ShapeModel
from edgefbg_ros.sim.presets import preset_of
from edgefbg_ros.sim.recordings import EpochRecordings

pytestmark = [pytest.mark.ros, pytest.mark.slow]
SHIPPED = REPO / SHIPPED_MODEL
BAGS = sorted(p.parent for p in (REPO / 'bags').rglob('metadata.yaml'))
RATE = 2.0
"""Player rate factor: twice real time keeps the set short and still loads the node."""
HOLD = max([2000] + [bag_topics(b)[TOPIC_SPECTRA].message_count for b in BAGS])
"""Spectra the node's reader history and pending queue hold: at least the largest bag."""


def tip_threshold_mm(card_metrics: dict) -> float:
    """Replay accuracy bound from the model card: its test median tip error (``edgefbg.metrics``).

    The card's median is a statement about a population of sessions (its 96 test sessions), so
    it bounds the calibration bags *pooled*: the median tip error over all their replayed
    samples must not be worse than the card's. A single session lies above the population's
    median about half the time even for a correct model (``edgefbg_cnn@1b339146dba6`` scored
    ``setup1_session10707`` above its card's median while the pool of three lay well below
    it), so each bag alone is held to an oracle bound instead, which a model that ignores its
    input cannot meet: the bag's own constant mean shape (bags/README.md lists it per bag).
    Being deterministic (same model, same bytes), the replay gives the same numbers every
    run, so neither bound needs slack for noise.
    """
    return float(card_metrics['tip_mm']['median'])


@functools.cache
def _card_prior_of(model) -> str | None:
    """`card_population_prior` of a model file, read once per file for every bag's test."""
    return card_population_prior(ShapeModel(model).metadata)


def card_population_prior(metadata: dict) -> str | None:
    """The twin preset whose shape prior the card's test population had, where the file says.

    A model trained on a ``sim:`` stream was tested on recordings of that stream's preset
    (`EpochRecordings.described` reads a description written while ``paper`` was the smooth
    prior as ``smooth``); a model trained on files does not say (None).
    """
    try:
        source = json.loads(metadata.get('trained_on', '')).get('train_source') or {}
        return EpochRecordings.described(source)[0].preset
    except (ValueError, AttributeError, KeyError, TypeError):
        return None


def bag_prior(bag) -> str:
    """The twin preset a simulated bag was recorded with (its ``edgefbg.meta``, §6)."""
    custom = read_metadata(bag).get('custom_data') or {}
    return preset_of(json.loads(custom.get('edgefbg.meta', '{}')))


def other_motion(model, bags) -> str | None:
    """Why the model's card does not describe ``bags`` (a card tested on another motion than
    theirs: a smooth-prior model replaying realistic-motion bags), or None where it does or
    cannot say. Such bags are held to the pooled oracle bound only; per bag the model may
    lose to a bag's own mean shape (bags/README.md shows where and by how much)."""
    card, priors = _card_prior_of(model), {bag_prior(b) for b in bags}
    if card is None or priors == {card}:
        return None
    return f'the card was tested on `{card}` motion, the bags are {sorted(priors)}'


@pytest.fixture(scope='module')
def model(tmp_path_factory):
    if SHIPPED.exists():
        return SHIPPED
    path = tmp_path_factory.mktemp('model') / 'dummy.onnx'
    build_dummy_model(path)
    return path


@pytest.fixture(scope='module', params=['true', 'false'], ids=['inline', 'worker'])
def replays(model, request):
    """Replay every bag through one inference process; per bag: shapes, markers, n spectra.

    Once per batching mode of the node (``inline``: a lone frame runs on the executor's thread;
    ``false``: every frame goes through the batch worker), since each has its own hand-off.
    """
    if not BAGS:
        pytest.fail('bags/ holds no bag')
    return replay_bags(model, BAGS, request.param)


def replay_bags(model, bags, inline: str) -> dict:
    """``{bag: {topic: raw messages}, 'n': spectra}`` of ``bags`` played through one ``infer``
    serving ``model`` (``inline``: its parameter, ``'true'`` or ``'false'``)."""
    out = {}
    topics = {TOPIC_SHAPE: TYPE_SHAPE, TOPIC_DIAGNOSTICS: TYPE_DIAGNOSTICS, TOPIC_TIP: TYPE_TIP}
    with ros_context() as ctx:
        col = Collector(ctx, topics, name='replay_collector')
        ex = make_executor(ctx, col)
        infer = start('infer', f'model_path:={model}', 'warmup:=true', f'max_pending:={HOLD}',
                      f'inline:={inline}',
                      'latency_budget_ms:=0', 'diagnostics_period:=0.2',
                      'qos_overrides./fbg/spectra.subscription.reliability:=reliable',
                      f'qos_overrides./fbg/spectra.subscription.depth:={HOLD}')
        try:
            wait_for(lambda: col.subs[TOPIC_SHAPE].get_publisher_count() > 0
                     or infer.poll() is not None, 120,
                     lambda: f'the inference node\n{process_report({"infer": infer})}', ex)
            for bag in bags:
                out[bag] = _replay_one(bag, col, ex, infer)
        finally:
            rc_infer, err_infer = stop(infer, signal.SIGINT)
        col.destroy_node()
    assert rc_infer == 0, err_infer
    return out


def _replay_one(bag, col, ex, infer):
    n = bag_topics(bag)[TOPIC_SPECTRA].message_count
    for got in col.got.values():
        got.clear()
    player = start('player', f'bag:={bag}', f'rate:={RATE}', f'qos_depth:={HOLD}',
                   "topics:=['/fbg/spectra', '/fbg/wavelengths', '/mocap/markers']",
                   "wait_for_topics:=['/fbg/spectra:=1', '/fbg/wavelengths:=1']",
                   'wait_for_matched:=true')
    try:
        wait_for(lambda: col.count(TOPIC_SHAPE) >= n
                 or player.poll() not in (None, 0) or infer.poll() is not None,
                 180, lambda: _seen(col, n, bag, {'player': player, 'infer': infer}), ex)
        rc, err = stop(player, sig=None)
    finally:
        if player.poll() is None:
            stop(player, signal.SIGKILL)
    assert rc == 0, err
    # Anything extra (a second shape for a frame) would arrive right behind.
    for _ in range(25):
        ex.spin_once(timeout_sec=0.01)
    # Ground truth from the bag itself, not through DDS: a subscriber whose reader matches
    # the player's writer after the writer saw it (DDS matches the two ends separately) loses
    # the first markers, which a clean-clone CI run showed (229 of 400), and the accuracy
    # checks need every one; what the player publishes is tested in test_player_formats.
    marks = [r.rawdata for r in read_messages(bag, [TOPIC_MOCAP])]
    return {t: list(v) for t, v in col.got.items()} | {TOPIC_MOCAP: marks, 'n': n}


def _seen(col, n, bag, procs) -> str:
    """What a timed-out replay saw: counts per topic, the node's own counters, the processes."""
    counts = {TOPIC_SHAPE: col.count(TOPIC_SHAPE)}
    node = {}
    for raw in col.got[TOPIC_DIAGNOSTICS]:
        for status in m.deserialize(raw, TYPE_DIAGNOSTICS).status:
            if status.name.endswith('shape inference'):
                node = {kv.key: kv.value for kv in status.values}
    keys = ('received', 'published', 'rejected', 'dropped', 'pending', 'model_errors')
    sent = [m.cdr_to_spectra(r.rawdata)[1] for r in read_messages(bag, [TOPIC_SPECTRA])]
    shaped = {m.posearray_cdr_to_points(r)[1] for r in col.got[TOPIC_SHAPE]}
    missing = [i for i, stamp in enumerate(sent) if stamp not in shaped]
    where = f'spectra #{missing[0]}..#{missing[-1]} of {len(sent)}' if missing else 'none'
    return (f'{n} shapes from {bag.name}; collected {counts}; {len(missing)} '
            f'without a shape ({where}); the inference node\'s last /diagnostics (cumulative): '
            f'{({k: node.get(k) for k in keys})}\n{process_report(procs)}')


def _by_stamp(raws):
    return {stamp: pts for pts, stamp in map(m.posearray_cdr_to_points, raws)}


def _live_pairs(rep):
    shapes, marks = _by_stamp(rep[TOPIC_SHAPE]), _by_stamp(rep[TOPIC_MOCAP])
    stamps = sorted(shapes.keys() & marks.keys())
    return stamps, np.stack([shapes[s] for s in stamps]), np.stack([marks[s] for s in stamps])


@pytest.mark.parametrize('bag', BAGS, ids=[p.relative_to(REPO / 'bags').as_posix() for p in BAGS])
def test_every_spectrum_gives_exactly_one_shape_with_its_stamp(replays, bag):
    rep = replays[bag]
    spectra = [m.cdr_to_spectra(r.rawdata)[1] for r in read_messages(bag, [TOPIC_SPECTRA])]
    shapes = [m.posearray_cdr_to_points(r)[1] for r in rep[TOPIC_SHAPE]]
    assert len(shapes) == rep['n'] == len(spectra)
    assert collections.Counter(shapes) == collections.Counter(spectra)


@pytest.mark.parametrize('bag', BAGS, ids=[p.relative_to(REPO / 'bags').as_posix() for p in BAGS])
def test_offline_evaluate_agrees_with_the_live_replay(replays, bag, model, tmp_path):
    _assert_offline_agrees(replays[bag], bag, model, tmp_path)


def _assert_offline_agrees(rep, bag, model, tmp_path) -> None:
    """``edgefbg evaluate`` of ``model`` on ``bag`` gives the metrics of the live replay."""
    stamps, pred, truth = _live_pairs(rep)
    live = shape_metrics(pred, truth)
    assert cli(['evaluate', '--model', str(model), '--data', str(bag), '-o',
                str(tmp_path / 'report')]) == 0
    offline = json.loads((tmp_path / 'report' / 'metrics.json').read_text())
    assert offline['n'] == live['n'] == len(stamps)
    for key in ('tip_mm', 'rmse_mm'):
        for stat in ('median', 'mean', 'p95'):
            assert offline[key][stat] == pytest.approx(live[key][stat], abs=0.01), (key, stat)


def _recorded_model_id(bag):
    for r in read_messages(bag, [TOPIC_DIAGNOSTICS]):
        for status in m.deserialize(r.rawdata, TYPE_DIAGNOSTICS).status:
            if status.name.endswith('shape inference'):
                return status.hardware_id
    return None


LIVE = [b for b in BAGS if TOPIC_SHAPE in bag_topics(b)]


@pytest.mark.parametrize('bag', LIVE, ids=[p.relative_to(REPO / 'bags').as_posix() for p in LIVE])
def test_live_bag_shapes_are_what_the_replay_computes(replays, bag, model):
    recorded_id = _recorded_model_id(bag)
    if recorded_id != ShapeModel(model).model_id:
        pytest.skip(f'{bag.name} was recorded with model {recorded_id}, not {model.name}')
    recorded = _by_stamp(r.rawdata for r in read_messages(bag, [TOPIC_SHAPE]))
    replayed = _by_stamp(replays[bag][TOPIC_SHAPE])
    assert recorded.keys() == replayed.keys()
    np.testing.assert_allclose(np.stack([replayed[s] for s in sorted(recorded)]),
                               np.stack([recorded[s] for s in sorted(recorded)]), atol=1e-5)


def _tips_by_stamp(raws):
    """``{stamp_ns: (tip position [3], position covariance [3, 3])}`` of /fbg/tip messages."""
    out = {}
    for raw in raws:
        msg = m.deserialize(raw, TYPE_TIP)
        stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        p = msg.pose.pose.position
        cov = np.asarray(msg.pose.covariance, float).reshape(6, 6)[:3, :3]
        out[stamp] = (np.array([p.x, p.y, p.z]), cov)
    return out


TIPPED = [b for b in LIVE if TOPIC_TIP in bag_topics(b)]


@pytest.mark.parametrize('bag', TIPPED,
                         ids=[p.relative_to(REPO / 'bags').as_posix() for p in TIPPED])
def test_live_bag_tips_and_their_covariance_are_what_the_replay_computes(replays, bag, model):
    """A live bag of a model with a sigma holds one /fbg/tip per shape, at the shape's stamp
    and tip, with the covariance the replay computes."""
    recorded_id = _recorded_model_id(bag)
    if recorded_id != ShapeModel(model).model_id:
        pytest.skip(f'{bag.name} was recorded with model {recorded_id}, not {model.name}')
    recorded = _tips_by_stamp(r.rawdata for r in read_messages(bag, [TOPIC_TIP]))
    replayed = _tips_by_stamp(replays[bag][TOPIC_TIP])
    shapes = _by_stamp(r.rawdata for r in read_messages(bag, [TOPIC_SHAPE]))
    assert recorded.keys() == replayed.keys() == shapes.keys()
    for stamp, (tip, cov) in recorded.items():
        np.testing.assert_allclose(tip, shapes[stamp][-1], atol=1e-6)
        np.testing.assert_allclose(replayed[stamp][0], tip, atol=1e-5)
        np.testing.assert_allclose(replayed[stamp][1], cov, rtol=1e-4, atol=1e-12)
        assert np.all(np.diag(cov) > 0)


def _needs_shipped(model) -> None:
    if model != SHIPPED:
        pytest.skip(f'no shipped model yet ({SHIPPED_MODEL})')


@pytest.mark.parametrize('bag', BAGS, ids=[p.relative_to(REPO / 'bags').as_posix() for p in BAGS])
def test_replay_beats_the_bags_own_mean_shape(replays, bag, model):
    _needs_shipped(model)
    _, pred, truth = _live_pairs(replays[bag])
    median = shape_metrics(pred, truth)['tip_mm']['median']
    constant = np.repeat(np.nanmean(truth, axis=0, keepdims=True), len(truth), axis=0)
    baseline = shape_metrics(constant, truth)['tip_mm']['median']
    print(f'{bag.name}: replay median tip {median:.2f} mm (n={len(pred)}), bag mean shape '
          f'{baseline:.2f} mm')
    why = other_motion(model, [bag])
    if why:
        pytest.skip(f'{why}: held to the pooled bound only')
    assert median < baseline


def test_replayed_calibration_bags_are_as_accurate_as_the_model_card(replays, model):
    _needs_shipped(model)
    calibration = [b for b in BAGS if b not in LIVE]
    pairs = [_live_pairs(replays[b]) for b in calibration]
    pred = np.concatenate([p[1] for p in pairs])
    truth = np.concatenate([p[2] for p in pairs])
    median = shape_metrics(pred, truth)['tip_mm']['median']
    limit = tip_threshold_mm(json.loads(ShapeModel(model).metadata['metrics']))
    print(f'{len(calibration)} calibration bags: replay median tip {median:.2f} mm '
          f'(n={len(pred)}), card test median {limit:.2f} mm')
    assert len(calibration) >= 2
    why = other_motion(model, calibration)
    if why:
        # the card's figure is not the bags' population's: the pool is held to the oracle
        # bound a model that ignores its input cannot meet (the pooled mean shape)
        constant = np.repeat(np.nanmean(truth, axis=0, keepdims=True), len(truth), axis=0)
        limit = shape_metrics(constant, truth)['tip_mm']['median']
        print(f'{why}: pooled mean shape {limit:.2f} mm')
    assert median < limit


@pytest.mark.parametrize('bag', BAGS, ids=[p.relative_to(REPO / 'bags').as_posix() for p in BAGS])
def test_shipped_bags_honour_the_contract(bag):
    assert_honours_contract('bag', bag)


STATE_MODEL = REPO / 'models' / 'edgefbg_temporal.onnx'
"""The shipped model of the recent past (docs/design.md §4, a recurrent state)."""


@pytest.fixture(scope='module')
def state_replay():
    """The first calibration bag through ``infer`` serving the state model, batch worker
    (a backlog's frames are stepped one by one there); skipped in a checkout without it."""
    if not STATE_MODEL.exists():
        pytest.skip(f'no {STATE_MODEL.relative_to(REPO)} in this checkout')
    bag = next(b for b in BAGS if b not in LIVE)
    return bag, replay_bags(STATE_MODEL, [bag], 'false')[bag]


def test_a_state_model_replays_one_shape_per_spectrum_as_offline_evaluate_steps_it(
        state_replay, tmp_path):
    """The node steps the state per stream in stamp order from zero states, as ``edgefbg
    evaluate`` runs a recording (docs/design.md §4): the same shapes, to the metrics' 0.01 mm."""
    bag, rep = state_replay
    assert ShapeModel(STATE_MODEL).is_stateful
    spectra = [m.cdr_to_spectra(r.rawdata)[1] for r in read_messages(bag, [TOPIC_SPECTRA])]
    shapes = [m.posearray_cdr_to_points(r)[1] for r in rep[TOPIC_SHAPE]]
    assert collections.Counter(shapes) == collections.Counter(spectra)
    _assert_offline_agrees(rep, bag, STATE_MODEL, tmp_path)
