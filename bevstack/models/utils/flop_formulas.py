"""FLOP rules for the CPU fused attention kernels that ``FlopCounterMode`` does not know.

torch's counter has formulas for the CUDA flash / efficient / cuDNN kernels, but on CPU
``F.scaled_dot_product_attention`` dispatches to ``_scaled_dot_product_flash_attention_for_cpu``,
which it would count as 0 FLOPs.  The cost is the same two batched matmuls (QK^T and AV).
"""
import torch
from torch.utils import flop_counter

aten = torch.ops.aten


def _register_once(target, formula) -> None:
    if target not in flop_counter.flop_registry:
        flop_counter.register_flop_formula(target)(formula)


def _cpu_sdpa_flop(query_shape, key_shape, value_shape, *args, out_shape=None, **kwargs) -> int:
    return flop_counter.sdpa_flop_count(query_shape, key_shape, value_shape)


def _cpu_sdpa_backward_flop(grad_out_shape, query_shape, key_shape, value_shape, *args,
                            out_shape=None, **kwargs) -> int:
    return flop_counter.sdpa_backward_flop_count(grad_out_shape, query_shape, key_shape, value_shape)


for _name, _formula in (('_scaled_dot_product_flash_attention_for_cpu', _cpu_sdpa_flop),
                        ('_scaled_dot_product_flash_attention_for_cpu_backward',
                         _cpu_sdpa_backward_flop)):
    if hasattr(aten, _name):
        _register_once(getattr(aten, _name), _formula)
