"""SIGINT/SIGTERM stop the nodes without deadlock, wherever the main thread is."""

import subprocess
import sys
import textwrap

import pytest

PROBE = textwrap.dedent('''
    import os, signal, sys
    from edgefbg_ros.nodes.common import stop_signals
    sig = signal.Signals[sys.argv[1]]
    before = signal.getsignal(sig)
    with stop_signals() as stop:
        with stop._cond:          # where the main thread is inside stop.wait()
            os.kill(os.getpid(), sig)
            for _ in range(10000):  # the handler runs here, on the main thread
                pass
            early = stop._flag
        print('set' if stop.wait(10.0) else 'not set', 'early' if early else 'late')
    print('restored' if signal.getsignal(sig) is before else 'not restored')
''')


@pytest.mark.parametrize('sig', ['SIGINT', 'SIGTERM'])
def test_a_signal_inside_the_stop_events_lock_stops_without_deadlock(sig):
    """The handler must not take the event's lock (Event.set in a handler hangs here)."""
    try:
        out = subprocess.run([sys.executable, '-c', PROBE, sig], capture_output=True,
                             text=True, timeout=60, check=True).stdout.split()
    except subprocess.TimeoutExpired:
        pytest.fail(f'{sig} while the main thread held the stop event\'s lock: deadlock')
    assert out == ['set', 'late', 'restored']
