"""The forward pass's precision: what ``--mixed-precision`` resolves to on this device, and why."""

from __future__ import annotations

import torch

from darenerf_plugin.utils.cpu import bf16_instructions


def resolve(mode: str, device: torch.device) -> tuple[bool, str]:
    """(bf16 autocast on?, the reason, for components.json). ``auto`` takes bf16 on CUDA only. On a CPU without
    bf16 instructions bf16 is emulated (a step took 4.6x the fp32 one); on a CPU with AVX512-BF16 a step took
    0.79-0.83x in the interleaved benchmark, but whole runs beside each other were slower in bf16, so a CPU keeps
    fp32 unless asked (BENCHMARKS.md, "bf16 autocast on this CPU"); the reason names the CPU's bf16 instructions."""
    if mode == "off":
        return False, "--mixed-precision off: fp32"
    if mode == "bf16":
        return True, "--mixed-precision bf16: bf16 autocast of the forward pass"
    if device.type == "cuda":
        return True, "auto on CUDA: bf16 autocast of the forward pass (parameters, gradients, Adam state fp32)"
    if device.type == "cpu":
        flags = bf16_instructions()
        if flags:
            return False, (f"auto on CPU: fp32; this CPU computes bf16 ({', '.join(flags)}): --mixed-precision bf16 "
                           "may be faster here (BENCHMARKS.md, bf16 autocast)")
        return False, ("auto on CPU: fp32; this CPU has no bf16 instructions (bf16 would be emulated, several "
                       "times slower)")
    return False, f"auto on {device.type}: fp32"
