"""ResNet 18/34/50/101 with torchvision's parameter names, so its ImageNet weights load as is.

Names: ``conv1, bn1, layer{1-4}.{i}.conv{1-3}/bn{1-3}, layer{k}.0.downsample.{0,1}``; the
classifier ``fc`` is not built (its keys are reported as unexpected when loading).
"""
from typing import Dict, List, Optional, Sequence, Tuple

import torch
from torch import nn

from bevstack.models.utils.pretrained import apply_init_cfg
from bevstack.models.utils.stages import check_out_indices
from bevstack.registry import BACKBONES


def _conv3x3(c_in: int, c_out: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False)


class BasicBlock(nn.Module):
    """Two 3x3 convs (ResNet-18/34)."""
    expansion = 1

    def __init__(self, c_in: int, planes: int, stride: int = 1,
                 downsample: Optional[nn.Module] = None):
        super().__init__()
        self.conv1, self.bn1 = _conv3x3(c_in, planes, stride), nn.BatchNorm2d(planes)
        self.conv2, self.bn2 = _conv3x3(planes, planes), nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        return self.relu(self.bn2(self.conv2(out)) + identity)


class Bottleneck(nn.Module):
    """1x1 -> 3x3 (strided, torchvision's "v1.5") -> 1x1 with 4x expansion (ResNet-50/101)."""
    expansion = 4

    def __init__(self, c_in: int, planes: int, stride: int = 1,
                 downsample: Optional[nn.Module] = None):
        super().__init__()
        width = planes * self.expansion
        self.conv1, self.bn1 = nn.Conv2d(c_in, planes, 1, bias=False), nn.BatchNorm2d(planes)
        self.conv2, self.bn2 = _conv3x3(planes, planes, stride), nn.BatchNorm2d(planes)
        self.conv3, self.bn3 = nn.Conv2d(planes, width, 1, bias=False), nn.BatchNorm2d(width)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        return self.relu(self.bn3(self.conv3(out)) + identity)


ARCH: Dict[int, Tuple[type, Tuple[int, ...]]] = {
    18: (BasicBlock, (2, 2, 2, 2)), 34: (BasicBlock, (3, 4, 6, 3)),
    50: (Bottleneck, (3, 4, 6, 3)), 101: (Bottleneck, (3, 4, 23, 3))}


@BACKBONES.register_module()
class ResNet(nn.Module):
    """Images (B, 3, H, W) -> tuple of stage outputs at strides 4, 8, 16, 32 (``out_indices``).

    ``frozen_stages``: -1 trains all; 0 freezes the stem; k freezes the stem and layer1..k.
    ``norm_eval``: keep every BatchNorm in eval mode (frozen statistics) while training.
    """

    def __init__(self, depth: int = 50, in_channels: int = 3,
                 out_indices: Sequence[int] = (0, 1, 2, 3), frozen_stages: int = -1,
                 norm_eval: bool = False, init_cfg: Optional[dict] = None):
        super().__init__()
        if depth not in ARCH:
            raise ValueError(f'ResNet: depth must be one of {sorted(ARCH)}, got {depth}')
        out_indices = check_out_indices('ResNet', out_indices)
        if not -1 <= frozen_stages <= 4:
            raise ValueError(f'ResNet: frozen_stages must be in -1..4, got {frozen_stages}')
        block, counts = ARCH[depth]
        self.depth, self.out_indices = depth, out_indices
        self.frozen_stages, self.norm_eval = frozen_stages, norm_eval
        self.conv1 = nn.Conv2d(in_channels, 64, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, stride=2, padding=1)
        c_in, stage_channels = 64, []
        for idx, n_blocks in enumerate(counts):
            planes = 64 * 2 ** idx
            layer = self._make_layer(block, c_in, planes, n_blocks, stride=1 if idx == 0 else 2)
            self.add_module(f'layer{idx + 1}', layer)
            c_in = planes * block.expansion
            stage_channels.append(c_in)
        self.out_channels: List[int] = [stage_channels[i] for i in self.out_indices]
        self.init_cfg = init_cfg
        self.load_report: Optional[dict] = None
        self.init_weights()
        self._freeze_stages()

    @staticmethod
    def _make_layer(block, c_in: int, planes: int, n_blocks: int, stride: int) -> nn.Sequential:
        downsample = None
        if stride != 1 or c_in != planes * block.expansion:
            downsample = nn.Sequential(
                nn.Conv2d(c_in, planes * block.expansion, 1, stride=stride, bias=False),
                nn.BatchNorm2d(planes * block.expansion))
        blocks = [block(c_in, planes, stride, downsample)]
        blocks += [block(planes * block.expansion, planes) for _ in range(n_blocks - 1)]
        return nn.Sequential(*blocks)

    def init_weights(self) -> None:
        """Kaiming init, then ``init_cfg=dict(type='Pretrained', checkpoint=PATH)`` if given."""
        for mod in self.modules():
            if isinstance(mod, nn.Conv2d):
                nn.init.kaiming_normal_(mod.weight, mode='fan_out', nonlinearity='relu')
            elif isinstance(mod, nn.BatchNorm2d):
                nn.init.ones_(mod.weight)
                nn.init.zeros_(mod.bias)
        self.load_report = apply_init_cfg(self, self.init_cfg, 'ResNet')

    def _frozen_modules(self) -> List[nn.Module]:
        if self.frozen_stages < 0:
            return []
        return [self.conv1, self.bn1] + [getattr(self, f'layer{i}')
                                         for i in range(1, self.frozen_stages + 1)]

    def _freeze_stages(self) -> None:
        for mod in self._frozen_modules():
            mod.eval()
            for param in mod.parameters():
                param.requires_grad_(False)

    def train(self, mode: bool = True) -> 'ResNet':
        super().train(mode)
        self._freeze_stages()
        if mode and self.norm_eval:
            for mod in self.modules():
                if isinstance(mod, nn.modules.batchnorm._BatchNorm):
                    mod.eval()
        return self

    def forward(self, x: torch.Tensor) -> Tuple[torch.Tensor, ...]:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))  # (B, 64, H/4, W/4)
        outs = []
        for idx in range(4):
            x = getattr(self, f'layer{idx + 1}')(x)  # stride 4 * 2^idx
            if idx in self.out_indices:
                outs.append(x)
            if idx >= max(self.out_indices):
                break
        return tuple(outs)
