"""What the bag reader, writer and repair agree on: rosbag2 MCAP layout facts and the error.

A bag (docs/design.md §6) is a directory with ``metadata.yaml`` (rosbag2 ``BagMetadata``,
version 9 in Jazzy) and ``<name>_<k>.mcap`` files (MCAP spec: magic, records, footer, magic).
"""

from __future__ import annotations

import struct

from edgefbg_ros.errors import BagError  # noqa: F401 (re-exported)

METADATA_VERSION = 9
"""rosbag2 ``BagMetadata`` version of Jazzy."""
MAGIC = b'\x89MCAP0\r\n'
"""MCAP magic at the start and the end of a file."""
FOOTER = struct.Struct('<BQQQI')
"""MCAP Footer record: opcode, length, summary_start, summary_offset_start, summary_crc."""
RECORD_HEADER = struct.Struct('<BQ')
"""Every MCAP record starts with its opcode and the length of its body."""
