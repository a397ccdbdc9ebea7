import threading
import time

import numpy as np
import pytest
from helpers_data import fake_arrays
from helpers_drivers import FakeSpectrometer, FakeTwin

from edgefbg_ros.contract import wavelength_grid
from edgefbg_ros.data.dataset.load import save_dataset
from edgefbg_ros.drivers import DeviceError, make_backend
from edgefbg_ros.drivers.acquisition import Acquisition, AcquisitionConfig
from edgefbg_ros.drivers.base import Pacer
from edgefbg_ros.drivers.replay import ReplayBackend
from edgefbg_ros.drivers.seabreeze import SeabreezeBackend, bin_edges, rebin_matrix
from edgefbg_ros.drivers.sim import SimBackend
from edgefbg_ros.drivers.window import SlidingWindow


class Collect:
    def __init__(self):
        self.items = []
        self.cond = threading.Condition()

    def __call__(self, triplet, stamp, markers):
        with self.cond:
            self.items.append((triplet, stamp, markers))
            self.cond.notify_all()

    def wait(self, n, timeout=10.0):
        with self.cond:
            return self.cond.wait_for(lambda: len(self.items) >= n, timeout)


def wait_for(cond, timeout=10.0):
    deadline = time.monotonic() + timeout
    while not cond() and time.monotonic() < deadline:
        time.sleep(0.005)
    return cond()


def test_sliding_window():
    w = SlidingWindow()
    assert w.push(np.full(125, 1.0)) is None and w.push(np.full(125, 2.0)) is None
    np.testing.assert_array_equal(w.push(np.full(125, 3.0))[:, 0], [1, 2, 3])
    np.testing.assert_array_equal(w.push(np.full(125, 4.0))[:, 0], [2, 3, 4])
    w.clear()
    assert w.push(np.full(125, 5.0)) is None


def test_sim_backend_windows_spectra_and_keeps_markers_with_their_triplet():
    backend = SimBackend(rate_hz=500.0, twin_factory=FakeTwin, clock=iter(range(10**6)).__next__)
    sink = Collect()
    acq = Acquisition(backend, sink).start()
    try:
        assert sink.wait(5)
    finally:
        acq.stop()
    triplet, stamp, markers = sink.items[0]
    np.testing.assert_array_equal(triplet[:, 0], [1001, 1002, 1003])
    assert markers[-1, 1] == pytest.approx(3e-4)
    stamps = [s for _, s, _ in sink.items]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    np.testing.assert_array_equal(backend.wavelengths, wavelength_grid())
    assert acq.triplets == acq.spectra - 2


def test_replay_from_npz_is_unchanged_and_stops_without_loop(tmp_path):
    arrays = fake_arrays(n=6)
    path = save_dataset(tmp_path / 'set.npz', arrays)
    backend = make_backend('replay', source=str(path), rate_hz=1000.0, loop=False,
                           restamp=False)
    sink = Collect()
    acq = Acquisition(backend, sink).start()
    assert wait_for(lambda: acq.state == 'done')
    acq.stop()
    assert len(sink.items) == 6
    np.testing.assert_array_equal(np.stack([t for t, _, _ in sink.items]), arrays['spectra'])
    assert [s for _, s, _ in sink.items] == arrays['stamp_ns'].tolist()
    np.testing.assert_array_equal(sink.items[2][2], arrays['points'][2])


def test_replay_loops_and_restamps_with_the_recorded_spacing():
    arrays = fake_arrays(n=3, rate_hz=200.0)

    class Src:
        spectra, stamp_ns = arrays['spectra'], arrays['stamp_ns']

    t = iter(range(0, 10**9, 7))
    backend = ReplayBackend(Src, loop=True, clock=t.__next__)
    assert backend.pacer.period == pytest.approx(0.005)
    sink = Collect()
    acq = Acquisition(backend, sink).start()
    try:
        assert sink.wait(7)
    finally:
        acq.stop()
    np.testing.assert_array_equal(sink.items[3][0], arrays['spectra'][0])
    assert backend.loops >= 2
    stamps = [s for _, s, _ in sink.items[:3]]
    assert [s - stamps[0] for s in stamps] == [0, 5_000_000, 10_000_000]
    assert -50_000_000 < stamps[0] <= 0      # the clock mapped back to the schedule's start
    assert sink.items[0][2] is None


def test_rebin_matrix_averages_by_overlap():
    src = np.linspace(340.0, 1030.0, 2048)
    grid = wavelength_grid().astype(np.float64)
    r, roi = rebin_matrix(src, grid)
    np.testing.assert_allclose(r.sum(axis=1), 1.0)
    np.testing.assert_allclose(r @ np.full(2048, 7.0)[roi], 7.0)
    np.testing.assert_allclose(r @ (3.0 * src[roi]), 3.0 * grid, rtol=2e-4)
    peak = np.exp(-((src - 840.0) / 0.8) ** 2)
    flux_src = (peak * np.diff(bin_edges(src)))[roi]
    flux_dst = (r @ peak[roi]) * np.diff(bin_edges(grid))
    assert flux_dst.sum() == pytest.approx(flux_src.sum(), rel=1e-3)
    with pytest.raises(DeviceError, match='covers'):
        rebin_matrix(np.linspace(820.0, 900.0, 500), grid)
    with pytest.raises(DeviceError, match='increasing'):
        rebin_matrix(src[::-1], grid)


@pytest.fixture
def fake_device():
    FakeSpectrometer.unplugged.clear()
    FakeSpectrometer.opened.clear()
    yield FakeSpectrometer
    FakeSpectrometer.unplugged.clear()


def test_seabreeze_reads_resamples_subtracts_dark(fake_device, tmp_path):
    dark = np.full(125, 200.0, np.float32)
    np.save(tmp_path / 'dark.npy', dark)
    b = SeabreezeBackend(serial='USB4F0001', integration_time_us=20000, dark=str(tmp_path /
                         'dark.npy'), spectrometer_cls=fake_device, clock=lambda: 10**9)
    b.open()
    dev = fake_device.opened[-1]
    assert dev.serial_number == 'USB4F0001' and dev.integration_us == 20000
    assert b.hardware_id == 'USB4000:USB4F0001'
    s = b.acquire()
    assert s.spectrum.shape == (125,) and s.spectrum.dtype == np.float32
    np.testing.assert_allclose(s.spectrum, 500.0 + 1 - 200.0)
    assert s.stamp_ns == 10**9 - 10_000_000 and s.saturated is False
    dev.level = 70000.0
    assert b.acquire().saturated is True
    b.close()
    assert dev.closed


def test_seabreeze_first_available_and_bad_settings(fake_device):
    b = SeabreezeBackend(spectrometer_cls=fake_device)
    b.open()
    assert fake_device.opened[-1].serial_number == 'FLMS12345'
    with pytest.raises(DeviceError, match='serial NOPE'):
        SeabreezeBackend(serial='NOPE', spectrometer_cls=fake_device).open()
    with pytest.raises(DeviceError, match='integration time'):
        SeabreezeBackend(integration_time_us=10, spectrometer_cls=fake_device).open()
    with pytest.raises(ValueError, match='125 bins'):
        SeabreezeBackend(dark=np.zeros(100), spectrometer_cls=fake_device)


def test_seabreeze_reconnects_with_backoff_after_unplug(fake_device):
    states = []
    b = SeabreezeBackend(spectrometer_cls=fake_device)
    sink = Collect()
    acq = Acquisition(b, sink, AcquisitionConfig(reconnect_min_s=0.02, reconnect_max_s=0.05),
                      on_state=lambda s, d: states.append(s)).start()
    try:
        assert sink.wait(3)
        fake_device.unplugged.set()
        assert wait_for(lambda: acq.state == 'disconnected' and len(states) >= 5)
        n_before = len(sink.items)
        first = fake_device.opened[0]
        assert first.closed
        fake_device.unplugged.clear()
        assert wait_for(lambda: acq.state == 'connected' and len(fake_device.opened) == 2)
        assert sink.wait(n_before + 2)
    finally:
        acq.stop()
    assert acq.reconnects == 1
    assert states[:2] == ['connecting', 'connected'] and 'disconnected' in states
    second = fake_device.opened[1]
    after = [t for t, _, _ in sink.items[n_before:]]
    assert after[0][0, 0] == pytest.approx(500.0 + 1)
    assert second.reads >= 3


def test_unknown_backend():
    with pytest.raises(ValueError, match='unknown driver backend'):
        make_backend('usb')


def test_a_slow_first_sample_does_not_stamp_later_ones_into_the_future():
    """Stamps are the schedule's deadlines on the clock: a 50 ms first acquisition (the twin
    simulating its first block) must not shift every later stamp 50 ms ahead of its deadline."""
    pacer = Pacer(100.0)
    pacer.wait()
    time.sleep(0.05)
    first = pacer.stamp(time.time_ns)
    pacer.wait()
    second = pacer.stamp(time.time_ns)
    assert second - first == 10_000_000
    assert second <= time.time_ns()


def test_sim_backend_serves_the_sensor_and_setup_asked_for():
    """``driver -p sensor:=K -p setup:=J``: another fiber, another day, live (issue 13)."""
    from edgefbg_ros.nodes.driver import DriverConfig, backend_options
    first = {}
    for sensor, setup in ((0, 0), (1, 0), (0, 1)):
        opts = backend_options(DriverConfig(sensor=sensor, setup=setup), clock=None)
        opts.pop('clock')
        b = SimBackend(**opts)
        assert b.twin.sensor_id == sensor and b.info()['sensor'] == sensor
        first[sensor, setup] = (b.twin.step()[0], b.twin.setup_id, b.hardware_id)
    assert len({v[2] for v in first.values()}) == 3
    assert first[0, 0][1] != first[0, 1][1] and first[1, 0][1] != first[0, 0][1]
    for key in ((1, 0), (0, 1)):
        assert np.abs(first[key][0] - first[0, 0][0]).max() > 1.0, key
