"""The live viewer's ROS-free core: page state, view model, web server, static page.

``edgefbg_ros.nodes.viewer`` subscribes to the topics of docs/design.md §3 and feeds the raw
CDR bytes to :class:`~edgefbg_ros.viewer.state.LiveState`; :mod:`edgefbg_ros.viewer.server`
serves the page in ``static/`` and pushes the newest view model over a WebSocket. Nothing
here imports rclpy, so the view model is tested with bytes made by the ``rosbags`` typestore.
:mod:`~edgefbg_ros.viewer.process` runs the viewer node as a child process (``edgefbg demo
--view``, the pipeline benchmark); ``test/helpers_browser.py`` drives a headless
Chromium on the page (the browser test, the benchmark, screenshots). docs/viewer.md.
"""
