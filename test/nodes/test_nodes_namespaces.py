"""Two fibers side by side in two namespaces, without a remap (docs/design.md §3).

The nodes create their topics relative to their namespace, so a driver and an inference node
in ``/left`` and another pair in ``/right`` (one given ``namespace=``, the other
``-r __ns:=``) run in one process and one executor without meeting; each pair stamps its own
``frame_id``. The root namespace keeps the names of §3 (test_nodes_driver and the replay
tests cover it). Bags keep root names whatever the namespace: a fiber recorded in ``/left``
plays into ``/right``, where the player waits for the inference node's reader to have matched
it (``wait_for_matched``) and so loses no frame.
"""

import threading

import pytest
from geometry_msgs.msg import PoseArray
from helpers_nodes import make_executor, ros_context, spin_until, stamp_ns
from helpers_onnx import build_dummy_model
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy

from edgefbg_ros.contract import (
    NODE_TOPICS,
    TOPIC_DIAGNOSTICS,
    TOPIC_MARKERS,
    TOPIC_TIP,
    TOPIC_TYPES,
    node_topic,
)
from edgefbg_ros.data.bag import messages as m
from edgefbg_ros.data.bag.reader import bag_topics, read_messages
from edgefbg_ros.data.bag.record import RecorderConfig
from edgefbg_ros.errors import ParameterError
from edgefbg_ros.nodes.driver import DriverNode
from edgefbg_ros.nodes.infer import InferNode
from edgefbg_ros.nodes.player import PlayerNode
from edgefbg_ros.nodes.recorder import RecorderNode

SIDES = ('left', 'right')
FIBER_TOPICS = ('/fbg/spectra', '/fbg/wavelengths', '/fbg/shape', '/fbg/path', '/mocap/markers')


class Shapes(Node):
    """Collects ``/left/fbg/shape`` and ``/right/fbg/shape`` (and anything on ``/fbg/shape``)."""

    def __init__(self, ctx):
        super().__init__('shapes', context=ctx, use_global_arguments=False)
        q = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.got = {t: [] for t in ('/left/fbg/shape', '/right/fbg/shape', '/fbg/shape')}
        for topic, box in self.got.items():
            self.create_subscription(PoseArray, topic, box.append, q)


def _pair(ctx, side: str, model):
    """Driver (twin at 20 Hz) and infer in ``/side``, both with frame_id ``side_base``."""
    frame = Parameter('frame_id', value=f'{side}_base')
    where = ({'namespace': f'/{side}'} if side == 'left'
             else {'cli_args': ['--ros-args', '-r', f'__ns:=/{side}']})
    infer = InferNode(context=ctx, parameter_overrides=[
        frame, Parameter('model_path', value=str(model)), Parameter('warmup', value=False),
        Parameter('latency_budget_ms', value=0.0)], **where)
    driver = DriverNode(context=ctx, parameter_overrides=[
        frame, Parameter('backend', value='sim'), Parameter('rate_hz', value=20.0),
        Parameter('seed', value=SIDES.index(side))], **where)
    return driver, infer


@pytest.mark.slow
def test_two_fibers_in_two_namespaces_keep_their_topics_and_frames(tmp_path):
    model = build_dummy_model(tmp_path / 'm.onnx')
    with ros_context() as ctx:
        shapes = Shapes(ctx)
        nodes = [shapes]
        ex = make_executor(ctx)
        try:
            for side in SIDES:
                nodes += _pair(ctx, side, model)
            for n in nodes:
                ex.add_node(n)
            assert spin_until(ex, lambda: all(len(shapes.got[f'/{s}/fbg/shape']) >= 3
                                              for s in SIDES), 20)
            for side in SIDES:
                got = shapes.got[f'/{side}/fbg/shape']
                assert {msg.header.frame_id for msg in got} == {f'{side}_base'}
                assert all(len(msg.poses) == 21 for msg in got)
            for topic in FIBER_TOPICS:   # nothing in the root namespace, nothing crossed over
                assert shapes.count_publishers(topic) == 0, topic
                for side in SIDES:
                    assert shapes.count_publishers(f'/{side}{topic}') == 1, (side, topic)
            assert shapes.got['/fbg/shape'] == []
            assert shapes.count_publishers(TOPIC_DIAGNOSTICS) == 4   # absolute, shared
            left_infer, right_infer = nodes[2], nodes[4]
            assert left_infer.sub_spectra.topic_name == '/left/fbg/spectra'
            assert right_infer.pub_shape.topic_name == '/right/fbg/shape'
        finally:
            ex.shutdown()
            for n in nodes:
                n.destroy_node()


def test_node_names_are_relative_and_bags_keep_root_names():
    assert NODE_TOPICS == {t: t.lstrip('/') if t != TOPIC_DIAGNOSTICS else t
                           for t in (*TOPIC_TYPES, TOPIC_MARKERS, TOPIC_TIP)}
    assert node_topic('/fbg/spectra') == 'fbg/spectra' and node_topic('/tf') == '/tf'

    def in_left(name):     # resolve_topic_name of a node in /left named recorder
        if name.startswith('~'):
            return '/left/recorder' + name[1:]
        if name == 'bad name':
            raise ValueError('invalid topic name')
        return name if name.startswith('/') else f'/left/{name}'

    cfg = RecorderConfig(topics=[*TOPIC_TYPES, '/tf', 'extra', '~/own'], regex='/other/.*')
    names = cfg.bag_names(in_left)
    assert names == {'/left/fbg/spectra': '/fbg/spectra',
                     '/left/fbg/wavelengths': '/fbg/wavelengths',
                     '/left/fbg/shape': '/fbg/shape', '/left/fbg/path': '/fbg/path',
                     '/left/mocap/markers': '/mocap/markers', '/diagnostics': '/diagnostics',
                     '/tf': '/tf', '/left/extra': '/extra', '/left/recorder/own':
                     '/left/recorder/own'}
    assert cfg.stored_name('/fbg/spectra', names) is None   # the root fiber is not ours
    assert cfg.stored_name('/other/x', names) == '/other/x'
    with pytest.raises(ParameterError, match="'topics' entry 'bad name'"):
        RecorderConfig(topics=['bad name']).bag_names(in_left)


def test_a_fiber_recorded_in_left_plays_into_right_without_losing_a_frame(tmp_path):
    model = build_dummy_model(tmp_path / 'm.onnx')
    bag = tmp_path / 'bag'
    with ros_context() as ctx:
        driver = DriverNode(context=ctx, namespace='/left', parameter_overrides=[
            Parameter('rate_hz', value=50.0), Parameter('diagnostics_period', value=0.2)])
        recorder = RecorderNode(context=ctx, namespace='/left', parameter_overrides=[
            Parameter('output', value=str(bag)), Parameter('rescan_period', value=0.1)])
        ex = make_executor(ctx, driver, recorder)
        try:
            assert spin_until(ex, lambda: recorder.sink.received >= 60, 20)
        finally:
            ex.shutdown()
            driver.destroy_node()
            recorder.stop()
            recorder.destroy_node()
        stored = bag_topics(bag)
        assert set(stored) == {'/fbg/spectra', '/fbg/wavelengths', '/mocap/markers',
                               '/diagnostics'}
        sent = [m.cdr_to_spectra(r.rawdata)[1] for r in read_messages(bag, ['/fbg/spectra'])]

        shapes = Shapes(ctx)
        infer = InferNode(context=ctx, namespace='/right', parameter_overrides=[
            Parameter('model_path', value=str(model)), Parameter('warmup', value=False),
            Parameter('latency_budget_ms', value=0.0), Parameter('diagnostics_period', value=0.2),
            Parameter('qos_overrides./right/fbg/spectra.subscription.reliability',
                      value='reliable'),
            Parameter('qos_overrides./right/fbg/spectra.subscription.depth', value=1000)])
        player = PlayerNode(context=ctx, cli_args=['--ros-args', '-r', '__ns:=/right'],
                            parameter_overrides=[
            Parameter('bag', value=str(bag)), Parameter('rate', value=4.0),
            Parameter('topics', value=['/fbg/spectra', '/fbg/wavelengths']),
            Parameter('wait_for_topics', value=['/fbg/spectra:=1', '/fbg/wavelengths:=1']),
            Parameter('wait_for_matched', value=True)])
        ex = make_executor(ctx, shapes, infer)
        playing = threading.Thread(target=player.play)
        try:
            assert player.pubs['/fbg/spectra'].topic_name == '/right/fbg/spectra'
            playing.start()
            assert spin_until(ex, lambda: len(shapes.got['/right/fbg/shape']) >= len(sent)
                              or not playing.is_alive() and infer.runner.idle
                              and len(shapes.got['/right/fbg/shape']) >= infer.sink.published,
                              30)
            playing.join(10)
            for _ in range(10):
                ex.spin_once(timeout_sec=0.01)
        finally:
            player.stopping.set()
            playing.join(10)
            ex.shutdown()
            for n in (player, infer, shapes):
                n.destroy_node()
    assert [stamp_ns(p.header) for p in shapes.got['/right/fbg/shape']] == sent
    assert shapes.got['/left/fbg/shape'] == shapes.got['/fbg/shape'] == []
