"""``precision: auto`` picks bf16 only where the hardware has it (issue 15 item 4)."""

import numpy as np
import pytest
from helpers_learn import synthetic_dataset

from edgefbg_ros.learn import fit, preset
from edgefbg_ros.learn.precision import cpu_flags, native_bf16, resolve_precision


def test_cpu_flags_read_from_cpuinfo(tmp_path):
    info = tmp_path / 'cpuinfo'
    info.write_text('processor\t: 0\nflags\t\t: fpu sse2 avx512f amx_bf16\n\n'
                    'processor\t: 1\nflags\t\t: fpu\n')
    assert cpu_flags(info) == {'fpu', 'sse2', 'avx512f', 'amx_bf16'}
    assert cpu_flags(tmp_path / 'missing') == set()


@pytest.mark.parametrize('flags, want', [({'avx512f', 'avx2'}, 'fp32'),
                                         ({'avx512f', 'avx512_bf16'}, 'bf16'),
                                         ({'amx_bf16', 'amx_tile'}, 'bf16'), (set(), 'fp32')])
def test_auto_uses_bf16_only_with_native_support(flags, want):
    used, why = resolve_precision('auto', 'cpu', flags)
    assert used == want
    assert why.startswith('auto: ')
    assert ('no avx512_bf16' in why) == (want == 'fp32')


def test_explicit_choices_are_honoured_and_emulation_is_said():
    assert resolve_precision('fp32', 'cpu', {'amx_bf16'})[0] == 'fp32'
    used, why = resolve_precision('bf16', 'cpu', set())
    assert used == 'bf16' and 'emulated' in why
    assert 'emulated' not in resolve_precision('bf16', 'cpu', {'avx512_bf16'})[1]
    assert native_bf16('cpu', {'avx512_bf16'})[0]
    with pytest.raises(ValueError, match='precision'):
        resolve_precision('fp16', 'cpu', set())


def test_presets_default_to_auto_and_fit_records_the_choice():
    cfg = preset('tiny')
    assert cfg.precision == 'auto' and preset('paper').precision == 'auto'
    cfg.epochs = 1
    ds = synthetic_dataset(200, 4, seed=1)
    res = fit(cfg, ds.subset(np.arange(150)), ds.subset(np.arange(150, 200)), progress=False)
    assert res.info['precision'] == dict(zip(('used', 'why'), resolve_precision('auto', 'cpu')))
    cfg.precision = 'half'
    with pytest.raises(ValueError, match='precision must be one of'):
        cfg.validate()
