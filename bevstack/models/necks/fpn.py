"""Feature pyramid network (Lin et al. 2017): lateral 1x1 + top-down sum + 3x3 smoothing."""
from typing import List, Sequence, Tuple, Union

import torch
import torch.nn.functional as F
from torch import nn

from bevstack.registry import NECKS


@NECKS.register_module()
class FPN(nn.Module):
    """Backbone levels (B, C_i, H_i, W_i) -> ``num_outs`` maps of ``out_channels`` channels.

    Inputs from ``start_level`` on are used.  Extra levels beyond them are stride-2 3x3 convs
    (``add_extra_convs='on_input'`` from the last input, ``'on_output'`` from the last output)
    or, with ``add_extra_convs=False``, stride-2 max pooling.
    """

    def __init__(self, in_channels: Sequence[int], out_channels: int = 256, num_outs: int = 4,
                 start_level: int = 0, add_extra_convs: Union[bool, str] = 'on_output',
                 relu_before_extra_convs: bool = False):
        super().__init__()
        self.in_channels = list(in_channels)
        n_used = len(self.in_channels) - start_level
        if not 0 <= start_level < len(self.in_channels):
            raise ValueError(f'FPN: start_level={start_level} outside in_channels {in_channels}')
        if num_outs < n_used:
            raise ValueError(f'FPN: num_outs={num_outs} < the {n_used} inputs used from '
                             f'start_level={start_level}')
        if add_extra_convs is True:
            add_extra_convs = 'on_input'
        if add_extra_convs not in (False, 'on_input', 'on_output'):
            raise ValueError(f"FPN: add_extra_convs must be False, 'on_input' or 'on_output', "
                             f'got {add_extra_convs!r}')
        self.out_channels, self.num_outs, self.start_level = out_channels, num_outs, start_level
        self.add_extra_convs, self.relu_before_extra_convs = add_extra_convs, relu_before_extra_convs
        used = self.in_channels[start_level:]
        self.lateral_convs = nn.ModuleList(nn.Conv2d(c, out_channels, 1) for c in used)
        self.fpn_convs = nn.ModuleList(nn.Conv2d(out_channels, out_channels, 3, padding=1)
                                       for _ in used)
        self.extra_convs = nn.ModuleList()
        if add_extra_convs:
            for idx in range(num_outs - n_used):
                c_in = used[-1] if idx == 0 and add_extra_convs == 'on_input' else out_channels
                self.extra_convs.append(nn.Conv2d(c_in, out_channels, 3, stride=2, padding=1))
        for conv in self.modules():
            if isinstance(conv, nn.Conv2d):
                nn.init.xavier_uniform_(conv.weight)
                nn.init.zeros_(conv.bias)

    def forward(self, inputs: Sequence[torch.Tensor]) -> Tuple[torch.Tensor, ...]:
        if len(inputs) != len(self.in_channels):
            raise ValueError(f'FPN: built for {len(self.in_channels)} inputs, got {len(inputs)}')
        used = list(inputs[self.start_level:])
        laterals: List[torch.Tensor] = [conv(x) for conv, x in zip(self.lateral_convs, used)]
        for idx in range(len(laterals) - 1, 0, -1):  # top-down pathway
            laterals[idx - 1] = laterals[idx - 1] + F.interpolate(
                laterals[idx], size=laterals[idx - 1].shape[-2:], mode='nearest')
        outs = [conv(lat) for conv, lat in zip(self.fpn_convs, laterals)]
        if not self.add_extra_convs:
            while len(outs) < self.num_outs:
                outs.append(F.max_pool2d(outs[-1], 1, stride=2))
            return tuple(outs)
        for idx, conv in enumerate(self.extra_convs):
            src = used[-1] if idx == 0 and self.add_extra_convs == 'on_input' else outs[-1]
            if self.relu_before_extra_convs and idx > 0:
                src = F.relu(src)
            outs.append(conv(src))
        return tuple(outs)
