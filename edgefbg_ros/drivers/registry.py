"""Backends by name (the driver's ``backend`` parameter).

Each backend's module is imported only when that backend is made (through ``importlib``, like
the command line's verb table): a backend must not pay for another's dependencies. ``sim`` runs
the digital twin (scipy), ``replay`` loads data sets and bags (mcap, rosbags), ``seabreeze``
opens a spectrometer (the optional ``seabreeze`` package), so a driver on a spectrometer starts
where scipy is not installed.
"""

from __future__ import annotations

import importlib

from edgefbg_ros.drivers.base import Backend
from edgefbg_ros.errors import ConfigError

_CLASSES = {
    'sim': ('edgefbg_ros.drivers.sim', 'SimBackend'),
    'replay': ('edgefbg_ros.drivers.replay', 'ReplayBackend'),
    'seabreeze': ('edgefbg_ros.drivers.seabreeze', 'SeabreezeBackend'),
}
BACKENDS = tuple(_CLASSES)


def backend_class(name: str) -> type[Backend]:
    """The class of backend ``name``, its module imported now.

    A third-party package the backend needs and that is not installed is a ConfigError that
    names it (the driver refuses to start with that line).
    """
    if name not in _CLASSES:
        raise ValueError(f"unknown driver backend '{name}'; choose one of {BACKENDS}")
    module, cls = _CLASSES[name]
    try:
        return getattr(importlib.import_module(module), cls)
    except ModuleNotFoundError as exc:
        if not exc.name or exc.name.split('.')[0] == 'edgefbg_ros':
            raise
        raise ConfigError(f"driver backend '{name}' needs the Python package "
                          f"'{exc.name.split('.')[0]}', which is not installed") from exc


def make_backend(name: str, **options) -> Backend:
    """Construct the backend ``name`` with its keyword options."""
    return backend_class(name)(**options)
