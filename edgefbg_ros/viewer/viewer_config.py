"""Parameters of the viewer (``config/viewer.yaml`` holds the same defaults)."""

from __future__ import annotations

from dataclasses import dataclass, field

from edgefbg_ros.errors import ParameterError
from edgefbg_ros.params import check_fields, doc


@dataclass
class ViewerConfig:
    """What the viewer node serves and how it judges its topics.

    The defaults bind to the loopback interface only (docs/design.md §3: never all interfaces
    unless asked): the page shows the lab's live data to whoever can reach the port.
    The node takes the ``live`` ones (when a topic counts as silent) at once; the others shape
    the server, the subscriptions or what a page is sent when it opens: read-only.
    """

    host: str = field(default='127.0.0.1', metadata=doc(
        "address to listen on; '0.0.0.0' serves every interface (only when asked)"))
    port: int = field(default=8765, metadata=doc(
        'TCP port of the page; 0 = any free port', ge=0, le=65535))
    send_hz: float = field(default=50.0, metadata=doc(
        'view-model updates pushed to each page per second (newest only, stale ones dropped)',
        gt=0))
    spectra_hz: float = field(default=10.0, metadata=doc(
        '/fbg/spectra triplets decoded and pushed per second (all are counted for the rate)',
        gt=0))
    stale_s: float = field(default=1.0, metadata=doc(
        'a data topic silent this long is shown as "no data"', gt=0, live=True))
    diagnostics_stale_s: float = field(default=3.0, metadata=doc(
        '/diagnostics silent this long is shown as "no data" (nodes publish once a second)',
        gt=0, live=True))
    rate_window_s: float = field(default=2.0, metadata=doc(
        'seconds over which the rates in and out are counted', gt=0))
    error_window: int = field(default=1000, metadata=doc(
        'shape/mocap pairs in the live median tip error', ge=1))
    trail_s: float = field(default=2.0, metadata=doc('seconds of tip trail drawn in 3-D', gt=0))
    qos_depth: int = field(default=50, metadata=doc(
        'history depth of the best-effort subscriptions', ge=1))
    nice: int = field(default=10, metadata=doc(
        'CPU niceness the viewer lowers itself to (0 = unchanged): on a small machine the '
        'sensor pipeline gets the CPU first, the page what is left', ge=0, le=19))
    foxglove_port: int = field(default=0, metadata=doc(
        'also serve the topics to the Foxglove app on ws://host:foxglove_port (0 = off; '
        'needs the foxglove-sdk package, extra [foxglove])', ge=0, le=65535))

    def __post_init__(self) -> None:
        """Refuse settings that cannot work, naming the parameter (``host`` is required)."""
        check_fields(self)
        if not self.host:
            raise ParameterError("parameter 'host' must not be empty (e.g. '127.0.0.1')")
