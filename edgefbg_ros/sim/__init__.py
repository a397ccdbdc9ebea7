"""The edge-FBG digital twin: shapes -> optics -> spectrometer (physics §5; issue 2 §2).

ROS-free, numpy/scipy only. `simulate_dataset` writes docs/design.md §5 data sets;
`live.LiveTwin` streams one spectrum per call for the driver's ``sim`` backend;
`presets.get_preset` gives the ``ideal``, ``paper`` and ``harsh`` configurations.
"""

from .presets import PRESETS, get_preset
from .simulate import simulate_dataset

__all__ = ['PRESETS', 'get_preset', 'simulate_dataset']
