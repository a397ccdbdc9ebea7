"""The viewer node as a child process, for ``edgefbg demo --view`` and the pipeline benchmark.

The viewer always runs in a process of its own (its web server and JSON encoding must not
take the GIL from the inference node): ``python -m edgefbg_ros.nodes.viewer``, the same
interpreter as the caller, so it works in a pip venv and in a sourced colcon workspace alike.
The URL is read from the line ``viewer: open URL`` it prints once it is serving.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time

URL_PREFIX = 'viewer: open '


class ViewerProcess:
    """Start with ``start()`` (returns the URL), end with ``stop()``; a context manager."""

    def __init__(self, *params: str) -> None:
        """``params``: ROS parameters as ``name:=value`` (e.g. ``port:=0``)."""
        self.cmd = [sys.executable, '-m', 'edgefbg_ros.nodes.viewer', '--ros-args',
                    *(a for p in params for a in ('-p', p))]
        self.proc: subprocess.Popen | None = None
        self.url: str | None = None
        self.lines: list[str] = []
        self._found = threading.Event()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line)
            if line.startswith(URL_PREFIX) and not self._found.is_set():
                self.url = line[len(URL_PREFIX):].strip()
                self._found.set()
        self._found.set()

    def start(self, timeout: float = 60.0) -> str:
        """Run the viewer; its URL. RuntimeError with its output if it exits or hangs."""
        self.proc = subprocess.Popen(self.cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True)
        threading.Thread(target=self._read, name='viewer-output', daemon=True).start()
        deadline = time.monotonic() + timeout
        while not self._found.wait(0.1):
            if time.monotonic() > deadline:
                break
        if self.url is None:
            self.stop()
            output = ''.join(self.lines).strip()[-2000:]
            raise RuntimeError(f'the viewer did not start: {output or "no output"}')
        return self.url

    def stop(self, timeout: float = 15.0) -> int | None:
        """SIGINT (a clean ROS shutdown), then SIGKILL after ``timeout``; the exit code."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout)
        return self.proc.returncode

    def __enter__(self) -> ViewerProcess:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
