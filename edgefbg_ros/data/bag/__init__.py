"""rosbag2 MCAP bags, ROS-free (docs/design.md §6), one module per concern.

In the order they depend on each other:

``messages`` numpy ↔ CDR for the project's topics; ``qos`` the offered QoS of bag topics and
the recorder's and player's rules; ``format`` what the reader and writer share (magic, record
header, metadata version, :class:`~edgefbg_ros.data.bag.format.BagError`); ``writer`` and
``repair`` writing and recovering bags; ``reader`` reading them; ``record`` and ``play`` the
ROS-free loops of the recorder and the player nodes. The package itself imports nothing.
"""
