import numpy as np
import pytest

from edgefbg_ros.sim.figures import bend_spectra
from edgefbg_ros.sim.presets import get_preset
from edgefbg_ros.sim.twin import Twin


def test_bend_spectra_show_rising_and_falling_peaks():
    twin = Twin(get_preset('ideal'))
    spectra = bend_spectra(twin, 20.0)
    base = twin.line_areas(spectra['straight']).reshape(5, 3)
    right = twin.line_areas(spectra['outer side right (0 deg)']).reshape(5, 3) / base
    top = twin.line_areas(spectra['outer side top (90 deg)']).reshape(5, 3) / base
    assert np.all(right[:, 2] > 1.05) and np.all(right[:, 0] < 0.95)
    assert np.all(top[:, 1] > 1.05)


@pytest.mark.slow
def test_cli_figures_writes_pngs(tmp_path):
    from edgefbg_ros.cli import main

    assert main(['figures', '-o', str(tmp_path), '--preset', 'paper']) == 0
    pngs = sorted(p.name for p in tmp_path.glob('*.png'))
    assert pngs == ['shapes_paper.png', 'spectra_ideal.png', 'spectra_paper.png']
    assert all((tmp_path / p).read_bytes()[:4] == b'\x89PNG' for p in pngs)
