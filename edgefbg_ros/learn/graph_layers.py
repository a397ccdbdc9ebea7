"""Where a model file's layers are, read from its ONNX graph (docs/design.md §4).

Shared by the verbs that rewrite an exported file: day calibration
(`edgefbg_ros.learn.calibrate.corrections`, which adapts the network's layers) and the
uncertainty (`edgefbg_ros.learn.uncertainty`, which reads the network's head's input and adds
a ``points_sigma`` head beside it, whose nodes are not the network's).
"""

from __future__ import annotations

import onnx

from edgefbg_ros.contract import MODEL_STATE_PREFIX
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


def refuse_state(proto: onnx.ModelProto, verb: str) -> None:
    """:class:`ModelContractError` where ``proto`` is a model of the recent past.

    Its graph takes a recurrent state (docs/design.md §4, inputs ``state_*``) that the verbs
    rewriting one frame's network (``calibrate``, ``uncertainty``) do not carry along a
    recording yet: refused by name rather than fitted on frames without their past.
    """
    states = [i.name for i in proto.graph.input if i.name.startswith(MODEL_STATE_PREFIX)]
    if states:
        raise ModelContractError(
            f'edgefbg {verb}: the model is a model of the recent past (state inputs '
            f'{", ".join(states)}, docs/design.md §4), which {verb} does not adapt yet; '
            f'{verb} a 3-spectra model, or train the new day into the temporal model '
            '(edgefbg train --init-from MODEL.onnx)')
