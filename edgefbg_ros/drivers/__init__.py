"""ROS-free spectrometer driver backends and the acquisition loop around them.

Backends (``sim``, ``replay``, ``seabreeze``) implement :class:`~.base.Backend`;
:class:`~.acquisition.Acquisition` runs one in its own thread, keeps the sliding window of
three spectra and reconnects with back-off. ``make_backend(name, **options)`` picks one by name.
"""

from edgefbg_ros.drivers.base import Backend, DeviceError, Sample
from edgefbg_ros.drivers.registry import BACKENDS, make_backend

__all__ = ['BACKENDS', 'Backend', 'DeviceError', 'Sample', 'make_backend']
