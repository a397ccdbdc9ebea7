"""Where a model file's layers are, read from its ONNX graph (docs/design.md §4).

Shared by the verbs that rewrite an exported file: day calibration
(`edgefbg_ros.learn.calibrate.corrections`, which adapts the network's layers) and the
uncertainty (`edgefbg_ros.learn.uncertainty`, which reads the network's head's input and adds
a ``points_sigma`` head beside it, whose nodes are not the network's); both run a model of the
recent past along its recordings by its states' reset gap (`state_reset_ms`).
"""

from __future__ import annotations

import onnx

from edgefbg_ros.checks.model_file import declared_states
from edgefbg_ros.errors import ModelContractError

SIGMA_PREFIX = 'uncertainty/'
"""Names of the nodes and initializers of a spliced ``points_sigma`` head
(`edgefbg_ros.learn.uncertainty`): not part of the network that the corrections adapt."""


def head_layer(proto: onnx.ModelProto) -> tuple[str, str | None] | None:
    """(weight, bias or None) initializer names of the network's last Gemm, or None.

    A ``points_sigma`` head's Gemm (:data:`SIGMA_PREFIX`) is not the network's.
    """
    inits = {i.name for i in proto.graph.initializer}
    gemms = [n for n in proto.graph.node if n.op_type == 'Gemm' and n.input[1] in inits
             and not n.name.startswith(SIGMA_PREFIX)]
    if not gemms:
        return None
    ins = list(gemms[-1].input)
    return ins[1], ins[2] if len(ins) > 2 and ins[2] in inits else None


def state_reset_ms(proto: onnx.ModelProto) -> float | None:
    """The gap (ms) after which a model of the recent past starts its state again.

    The smallest ``reset_after_ms`` its ``edgefbg.state`` lists (docs/design.md §4), what the
    verbs that rewrite a file run it along recordings by, as ``evaluate`` and the node do;
    None for a model of one frame.
    """
    states = declared_states({p.key: p.value for p in proto.metadata_props})[0]
    if not states:
        return None
    if any(ms is None for ms in states.values()):
        raise ModelContractError(f'the model lists its states {sorted(states)} without a valid '
                                 'reset_after_ms (docs/design.md §4)')
    return min(states.values())
