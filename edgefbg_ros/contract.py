"""Constants fixed by the design contracts (docs/design.md §2–§6).

Everything that two parts of the project must agree on lives here, so that the simulator,
the data set and bag I/O, the model export and the nodes cannot drift apart.
"""

from __future__ import annotations

import numpy as np

BINS = 125
"""Wavelength bins per spectrum (docs/design.md §1)."""
WAVELENGTH_MIN_NM = 812.0
WAVELENGTH_MAX_NM = 871.0
SPECTRA_PER_SAMPLE = 3
"""Consecutive spectra per sample, oldest first (docs/design.md §3, `/fbg/spectra` height)."""
POINTS = 21
"""Markers / predicted points along the fiber, base first."""
FRAME_ID = 'fbg_base'
"""Sensor base frame: origin at the clamped base, x along the base tangent, z up (§2)."""

SHIPPED_MODEL = 'models/edgefbg_siamese.onnx'
"""The model ``infer`` and ``edgefbg demo`` run when none is named: the repository-relative
path, also the path under the installed share directory (models/README.md is its card). The
Siamese arm since 24d9078 (2026-12-22); ``models/edgefbg_cnn.onnx`` is the plain CNN beside
it."""

TOPIC_SPECTRA = '/fbg/spectra'
TOPIC_WAVELENGTHS = '/fbg/wavelengths'
TOPIC_SHAPE = '/fbg/shape'
TOPIC_PATH = '/fbg/path'
TOPIC_MOCAP = '/mocap/markers'
TOPIC_DIAGNOSTICS = '/diagnostics'
TOPIC_MARKERS = '/fbg/markers'
"""The ``markers`` node's drawing of the shape for RViz/Foxglove (§3); not recorded."""
TOPIC_TIP = '/fbg/tip'
"""Optional (§3): the tip pose with its covariance, where a model gives an uncertainty."""

TYPE_SPECTRA = 'sensor_msgs/msg/Image'
TYPE_WAVELENGTHS = 'std_msgs/msg/Float32MultiArray'
TYPE_SHAPE = 'geometry_msgs/msg/PoseArray'
TYPE_PATH = 'nav_msgs/msg/Path'
TYPE_MOCAP = 'geometry_msgs/msg/PoseArray'
TYPE_DIAGNOSTICS = 'diagnostic_msgs/msg/DiagnosticArray'
TYPE_MARKERS = 'visualization_msgs/msg/MarkerArray'
TYPE_TIP = 'geometry_msgs/msg/PoseWithCovarianceStamped'

TOPIC_TYPES = {
    TOPIC_SPECTRA: TYPE_SPECTRA,
    TOPIC_WAVELENGTHS: TYPE_WAVELENGTHS,
    TOPIC_SHAPE: TYPE_SHAPE,
    TOPIC_PATH: TYPE_PATH,
    TOPIC_MOCAP: TYPE_MOCAP,
    TOPIC_DIAGNOSTICS: TYPE_DIAGNOSTICS,
}
"""The ``TOPIC_*`` names are fully qualified, as in the root namespace: the names bags and data
sets store (docs/design.md §6), whatever namespace the nodes ran in."""

NODE_TOPICS = {topic: topic if topic == TOPIC_DIAGNOSTICS else topic.lstrip('/')
               for topic in (*TOPIC_TYPES, TOPIC_MARKERS, TOPIC_TIP)}
"""The names the nodes create for the topics of :data:`TOPIC_TYPES`, ``/fbg/markers`` and
``/fbg/tip`` (docs/design.md §3):
relative to the node's namespace (``fbg/shape``), so ``-r __ns:=/left`` moves a fiber to
``/left/fbg/...``; ``/diagnostics`` stays absolute."""


def node_topic(topic: str) -> str:
    """The name a node creates for the topic that bags store as ``topic``.

    Relative for the fiber's topics (:data:`NODE_TOPICS`); any other name unchanged.
    """
    return NODE_TOPICS.get(topic, topic)

SPECTRA_ENCODING = '32FC1'
SPECTRA_STEP = BINS * 4

MODEL_INPUT = 'spectra'
MODEL_OUTPUT = 'points'
MODEL_SIGMA_OUTPUT = 'points_sigma'
"""Optional second output (§4): float32 ``[N, 21]`` (isotropic) or ``[N, 21, 3]`` standard
deviations of the points in metres."""
SIGMA_90 = 2.5003
"""The 90 % point of an isotropic 3-D Gaussian's radius in sigmas (``sqrt(chi2.ppf(0.9, 3))``):
a calibrated ``points_sigma`` has the tip within this many sigmas for ~90 % of never-seen
samples (§4)."""
MODEL_STATE_PREFIX = 'state_'
"""Name prefix of a recurrent-state input of a model of the recent past (docs/design.md §4):
input ``state_<name>`` is fed back from the output of the same name plus
:data:`MODEL_STATE_OUTPUT_SUFFIX`, of the same shape, float32, dynamic batch first."""
MODEL_STATE_OUTPUT_SUFFIX = '_out'
"""Suffix of the output that gives the next frame's value of a state input (``state_past`` ->
``state_past_out``, docs/design.md §4)."""
MODEL_STATE_KEY = 'state'
"""The metadata key (``edgefbg.state``, docs/design.md §4) listing a model's states: a JSON
list of ``{"name": "state_<name>", "reset_after_ms": ms}``; the node starts a state from zeros
at start-up and after a stamp step longer than ``reset_after_ms`` (or one that does not
increase). Absent or ``[]``: a model without a state."""
MODEL_FORMAT_VERSION = '1'
MODEL_METADATA_KEYS = (
    'format_version', 'wavelength_min_nm', 'wavelength_max_nm', 'bins', 'spectra_per_sample',
    'points', 'input_scaling', 'target_scaling', 'architecture', 'trained_on', 'metrics',
)
"""Keys of the ONNX ``metadata_props``, each prefixed with ``edgefbg.`` (docs/design.md §4)."""
METADATA_PREFIX = 'edgefbg.'
MODEL_CALIBRATION_KEYS = ('calibrated_on', 'base_model')
"""Extra metadata keys of a model adapted by ``edgefbg calibrate`` (docs/design.md §4)."""
INPUT_SCALINGS = ('zscore1d', 'zscore_multi')
"""Values of ``edgefbg.input_scaling``."""
INPUT_NORMALIZATIONS = ('none', 'frame')
"""Values of the optional ``edgefbg.input_normalization`` (absent: ``none``): ``frame`` divides
each spectrum by its own mean count before the input scaling (docs/design.md §4)."""
TARGET_SCALINGS = ('M1', 'M2', 'M3', 'M4', 'curvature_bishop')
"""Values of ``edgefbg.target_scaling``: the paper's M1..M4, and ``curvature_bishop`` (Bishop
curvature at stations along the arc, integrated to the points inside the graph)."""

DATASET_KEYS = ('spectra', 'wavelengths', 'points', 'stamp_ns', 'session', 'setup', 'meta')
TRUTH_PREFIX = 'truth_'
"""Simulator-only extras; no tool downstream of the simulator may read them (docs/design.md §5)."""


def wavelength_grid() -> np.ndarray:
    """The 125 bin centres in nm: ``np.linspace(812, 871, 125)`` as float32."""
    return np.linspace(WAVELENGTH_MIN_NM, WAVELENGTH_MAX_NM, BINS).astype(np.float32)
