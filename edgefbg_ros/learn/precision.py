"""Training precision: ``auto`` picks bf16 autocast only where the hardware computes it natively.

On a CPU without AVX512-BF16 or AMX, torch emulates bf16 matrix products and the paper CNN
trains several times slower than in fp32 (benchmarks/README.md, ``bench_train.py
--precision``). ``auto`` therefore means bf16 on a CUDA device
that supports it and on a CPU whose flags list ``avx512_bf16`` or ``amx_bf16``, fp32 elsewhere;
``resolve_precision`` says which and why, for the training log and ``result.json``.
"""

from __future__ import annotations

from pathlib import Path

import torch

NATIVE_BF16_CPU_FLAGS = ('avx512_bf16', 'amx_bf16')
"""``/proc/cpuinfo`` flags of x86 CPUs that multiply bf16 in hardware."""


def cpu_flags(cpuinfo: str | Path = '/proc/cpuinfo') -> set[str]:
    """The CPU feature flags of the first processor listed in ``cpuinfo`` (empty if unreadable)."""
    try:
        text = Path(cpuinfo).read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        key, _, value = line.partition(':')
        if key.strip() in ('flags', 'Features'):
            return set(value.split())
    return set()


def native_bf16(device: str | torch.device, flags: set[str] | None = None) -> tuple[bool, str]:
    """(whether ``device`` computes bf16 natively, the evidence in words)."""
    dev = torch.device(device)
    if dev.type == 'cuda':
        ok = torch.cuda.is_available() and torch.cuda.is_bf16_supported()
        return ok, f'CUDA device {"supports" if ok else "does not support"} bf16'
    if dev.type != 'cpu':
        return False, f'no bf16 check for device type {dev.type!r}'
    flags = cpu_flags() if flags is None else flags
    found = [f for f in NATIVE_BF16_CPU_FLAGS if f in flags]
    if found:
        return True, f'CPU flags {", ".join(found)}'
    return False, f'CPU without native bf16 (no {" / ".join(NATIVE_BF16_CPU_FLAGS)} flag)'


def resolve_precision(requested: str, device: str | torch.device,
                      flags: set[str] | None = None) -> tuple[str, str]:
    """``(fp32 | bf16, reason)`` for a config's ``precision`` (``auto | fp32 | bf16``).

    An explicit ``bf16`` on hardware without it is honoured (emulated, slow) and the reason
    says so.
    """
    if requested == 'fp32':
        return 'fp32', 'fp32 requested'
    ok, why = native_bf16(device, flags)
    if requested == 'bf16':
        return 'bf16', 'bf16 requested' + ('' if ok else f' although emulated here: {why}')
    if requested != 'auto':
        raise ValueError(f"precision must be 'auto', 'fp32' or 'bf16', got {requested!r}")
    return ('bf16' if ok else 'fp32'), f'auto: {why}'
