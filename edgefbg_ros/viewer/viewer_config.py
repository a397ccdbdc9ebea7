"""Parameters of the viewer (``config/viewer.yaml`` holds the same defaults)."""

from __future__ import annotations

from dataclasses import dataclass, field


def _doc(text: str) -> dict:
    return {'doc': text}


@dataclass
class ViewerConfig:
    """What the viewer node serves and how it judges its topics.

    The defaults bind to the loopback interface only (docs/design.md §3: never all interfaces
    unless asked): the page shows the lab's live data to whoever can reach the port.
    """

    host: str = field(default='127.0.0.1', metadata=_doc(
        "address to listen on; '0.0.0.0' serves every interface (only when asked)"))
    port: int = field(default=8765, metadata=_doc('TCP port of the page; 0 = any free port'))
    send_hz: float = field(default=50.0, metadata=_doc(
        'view-model updates pushed to each page per second (newest only, stale ones dropped)'))
    spectra_hz: float = field(default=10.0, metadata=_doc(
        '/fbg/spectra triplets decoded and pushed per second (all are counted for the rate)'))
    stale_s: float = field(default=1.0, metadata=_doc(
        'a data topic silent this long is shown as "no data"'))
    diagnostics_stale_s: float = field(default=3.0, metadata=_doc(
        '/diagnostics silent this long is shown as "no data" (nodes publish once a second)'))
    rate_window_s: float = field(default=2.0, metadata=_doc(
        'seconds over which the rates in and out are counted'))
    error_window: int = field(default=1000, metadata=_doc(
        'shape/mocap pairs in the live median tip error'))
    trail_s: float = field(default=2.0, metadata=_doc('seconds of tip trail drawn in 3-D'))
    qos_depth: int = field(default=50, metadata=_doc(
        'history depth of the best-effort subscriptions'))
    nice: int = field(default=10, metadata=_doc(
        'CPU niceness the viewer lowers itself to (0..19; 0 = unchanged): on a small machine '
        'the sensor pipeline gets the CPU first, the page what is left'))
    foxglove_port: int = field(default=0, metadata=_doc(
        'also serve the topics to the Foxglove app on ws://host:foxglove_port (0 = off; '
        'needs the foxglove-sdk package, extra [foxglove])'))

    def __post_init__(self) -> None:
        """Refuse settings that cannot work, naming the parameter."""
        for name in ('port', 'foxglove_port'):
            if not 0 <= int(getattr(self, name)) <= 65535:
                raise ValueError(f'parameter {name} must be 0..65535, got {getattr(self, name)}')
        for name in ('send_hz', 'spectra_hz', 'stale_s', 'diagnostics_stale_s',
                     'rate_window_s', 'trail_s'):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f'parameter {name} must be > 0, got {getattr(self, name)}')
        if not 0 <= int(self.nice) <= 19:
            raise ValueError(f'parameter nice must be 0..19, got {self.nice}')
        for name in ('error_window', 'qos_depth'):
            if int(getattr(self, name)) < 1:
                raise ValueError(f'parameter {name} must be >= 1, got {getattr(self, name)}')
        if not self.host:
            raise ValueError("parameter host must not be empty (e.g. '127.0.0.1')")
