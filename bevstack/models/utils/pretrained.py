"""Loading a local pretrained checkpoint (e.g. torchvision ImageNet weights) into a module.

Checkpoints are read with ``torch.load(weights_only=True)``: a checkpoint is data, never code.
Keys that do not fit are reported (logged and returned), not silently dropped.
"""
import logging
import os
from typing import Dict, List, Optional

import torch
from torch import nn

logger = logging.getLogger(__name__)

NESTED_KEYS = ('state_dict', 'model')


def read_state_dict(path: str) -> Dict[str, torch.Tensor]:
    """A flat name -> tensor dict from ``path`` (nested under 'state_dict' / 'model' is accepted)."""
    if not os.path.isfile(path):
        raise FileNotFoundError(f"pretrained checkpoint '{path}' does not exist; set "
                                f"init_cfg=dict(type='Pretrained', checkpoint=PATH) to a local "
                                f'.pth file (e.g. torchvision resnet50 weights)')
    try:
        ckpt = torch.load(path, map_location='cpu', weights_only=True)
    except Exception as err:
        raise ValueError(f"pretrained checkpoint '{path}' could not be read as tensor data with "
                         f'torch.load(weights_only=True) ({type(err).__name__}: '
                         f'{str(err).splitlines()[0] if str(err) else ""}); expected a state dict '
                         f'saved with torch.save') from err
    for key in NESTED_KEYS:
        if isinstance(ckpt, dict) and isinstance(ckpt.get(key), dict):
            ckpt = ckpt[key]
            break
    if not isinstance(ckpt, dict) or not ckpt:
        raise ValueError(f"pretrained checkpoint '{path}' holds a {type(ckpt).__name__}, not a "
                         f'non-empty state dict of name -> tensor')
    bad = [k for k, v in ckpt.items() if not torch.is_tensor(v)]
    if bad:
        raise ValueError(f"pretrained checkpoint '{path}' has non-tensor entries {bad[:5]}; "
                         f"expected a state dict (or one nested under {list(NESTED_KEYS)})")
    return {(k[len('module.'):] if k.startswith('module.') else k): v for k, v in ckpt.items()}


def load_pretrained(module: nn.Module, path: str, prefix: str = '',
                    log: Optional[logging.Logger] = None) -> Dict[str, List[str]]:
    """Copy the matching tensors of ``path`` into ``module``; report what did not match.

    ``prefix`` selects a sub-dict (e.g. 'backbone.').  Returns and logs
    ``dict(missing=..., unexpected=..., shape_mismatch=...)``: model keys absent from the file,
    file keys absent from the model, and keys in both with different shapes (left at init).
    BatchNorm ``num_batches_tracked`` counters (absent from old torchvision files) are not
    reported as missing.
    """
    log = log or logger
    state = read_state_dict(path)
    if prefix:
        state = {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}
    own = module.state_dict()
    mismatch = [f'{k}: checkpoint {tuple(v.shape)} vs model {tuple(own[k].shape)}'
                for k, v in state.items() if k in own and own[k].shape != v.shape]
    loadable = {k: v for k, v in state.items() if k in own and own[k].shape == v.shape}
    module.load_state_dict(loadable, strict=False)
    report = dict(
        missing=sorted(k for k in own if k not in loadable and not k.endswith('num_batches_tracked')
                       and not any(m.startswith(k + ':') for m in mismatch)),
        unexpected=sorted(k for k in state if k not in own),
        shape_mismatch=sorted(mismatch))
    log.info('loaded %d/%d tensors from %s into %s; missing: %s; unexpected: %s; shape mismatch: %s',
             len(loadable), len(own), path, type(module).__name__, report['missing'] or 'none',
             report['unexpected'] or 'none', report['shape_mismatch'] or 'none')
    return report


def apply_init_cfg(module: nn.Module, init_cfg: Optional[dict], owner: str) -> Optional[Dict[str, List[str]]]:
    """``init_cfg=dict(type='Pretrained', checkpoint=PATH[, prefix='backbone.'])`` -> the load
    report of :func:`load_pretrained`; None when ``init_cfg`` is None."""
    if init_cfg is None:
        return None
    cfg = dict(init_cfg)
    if cfg.get('type') != 'Pretrained' or 'checkpoint' not in cfg:
        raise ValueError(f"{owner}: init_cfg must be dict(type='Pretrained', checkpoint=PATH"
                         f"[, prefix='backbone.']), got {init_cfg!r}")
    return load_pretrained(module, cfg['checkpoint'], prefix=cfg.get('prefix', ''))
