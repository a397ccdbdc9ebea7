"""Cost of building and serializing one shape (PoseArray + Path, 21 poses), per method.

    .venv/bin/python benchmarks/bench_shape_msgs.py [--n 3000]

``naive``: new messages, per-pose objects, then rclpy serialization (what ``publish(msg)``
does internally). ``reuse``: preallocated messages, fields set per pose, then serialization.
``cdr``: the node's ShapeCdr, numpy writes into a serialized template (publish raw bytes).
Also the tangent quaternions, which every method needs.
"""

import argparse
import time

import numpy as np
from geometry_msgs.msg import Pose, PoseArray, PoseStamped
from nav_msgs.msg import Path
from rclpy.serialization import serialize_message

from edgefbg_ros.nodes.shape_cdr import ShapeCdr
from edgefbg_ros.runtime.poses import tangent_quaternions


def naive(pts, q):
    pa, path = PoseArray(), Path()
    pa.header.frame_id = path.header.frame_id = 'fbg_base'
    for p, o in zip(pts.tolist(), q.tolist()):
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = p
        pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = o
        pa.poses.append(pose)
        ps = PoseStamped()
        ps.header.frame_id = 'fbg_base'
        ps.pose = pose
        path.poses.append(ps)
    return serialize_message(pa), serialize_message(path)


def make_reuse():
    pa, path = naive(np.zeros((21, 3)), np.tile([0, 0, 0, 1.0], (21, 1)))
    from rclpy.serialization import deserialize_message
    pa, path = deserialize_message(pa, PoseArray), deserialize_message(path, Path)

    def reuse(pts, q):
        for pose, ps, p, o in zip(pa.poses, path.poses, pts.tolist(), q.tolist()):
            for target in (pose, ps.pose):
                target.position.x, target.position.y, target.position.z = p
                (target.orientation.x, target.orientation.y, target.orientation.z,
                 target.orientation.w) = o
        return serialize_message(pa), serialize_message(path)
    return reuse


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('--n', type=int, default=3000)
    n = ap.parse_args().n
    rng = np.random.default_rng(0)
    pts = rng.normal(0, 0.1, (21, 3))
    q = tangent_quaternions(pts)
    cdr = ShapeCdr()
    methods = {'quaternions': lambda p, _: tangent_quaternions(p), 'naive': naive,
               'reuse': make_reuse(), 'cdr': lambda p, o: cdr.fill(p, o, 1)}
    print('| method | µs per shape (median of 5 runs) |\n|---|---|')
    for name, f in methods.items():
        runs = []
        for _ in range(5):
            t = time.perf_counter()
            for _ in range(n // 5):
                f(pts, q)
            runs.append((time.perf_counter() - t) / (n // 5) * 1e6)
        print(f'| {name} | {np.median(runs):.1f} |')


if __name__ == '__main__':
    main()
