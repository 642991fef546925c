"""The camera detection family (MultiTaskBEVDetector, its temporal form): tools/export.py's sample and flow.

Inputs ``img`` (B, N_cam, 3, H, W) normalised and ``ego2img`` (B, N_cam, 4, 4); outputs the decoded
fixed-size predictions with a ``valid`` mask (onnx_export.py); a temporal model exports in streaming
form (stream_export.py). ``--hit-sets SPLIT`` bakes the spatial cross-attention's query sets (static_hits.py).
"""
from __future__ import annotations

import torch

from ..errors import UsageError
from .dispatch import export_model
from .predictor import OnnxPredictor
from .prepare import prepare_for_export
from .stream_predictor import StreamingOnnxPredictor

__all__ = ['KINDS', 'export_sample', 'split_calibrations', 'export_cli']

KINDS = {'single_frame': OnnxPredictor, 'streaming': StreamingOnnxPredictor}


def export_sample(cfg, model, batch: int, img_size=None) -> dict:
    """Normalised noise images of the config's size and the benchmark's 6-camera ring rig."""
    from bevstack.benchmarks.rig import ring_rig
    hw = tuple(img_size or cfg.get('img_size') or ())
    if len(hw) != 2:
        raise UsageError(f'{cfg.filename}: no img_size in the config; pass --img-size H W')
    n_cam = int(getattr(model.bev_encoder, 'num_cams', 0) or getattr(getattr(model.bev_encoder, 'spatial', None),
                                                                      'num_cams', 6))
    rig = ring_rig(*hw)
    if rig.shape[0] != n_cam:
        raise UsageError(f'the model expects {n_cam} cameras; the export sample rig has {rig.shape[0]}')
    g = torch.Generator().manual_seed(0)
    return dict(img=torch.randn(batch, n_cam, 3, *hw, generator=g), ego2img=rig[None].repeat(batch, 1, 1, 1))


def split_calibrations(cfg, split: str, img_hw) -> torch.Tensor:
    """(S, N_cam, 4, 4) the ego2img of every sample of the config's ``split`` (its test pipeline)."""
    from bevstack.engine import build_dataset
    data = cfg.to_dict().get('data') or {}
    if split not in data:
        raise UsageError(f'{cfg.filename}: --hit-sets {split}: the config has no data.{split} (has '
                         f'{sorted(k for k in data if isinstance(data[k], dict))})')
    dataset = build_dataset(data, split)
    samples = [dataset[i] for i in range(len(dataset))]
    hw = tuple(samples[0]['img'].shape[-2:])
    if hw != tuple(img_hw):
        raise UsageError(f'--hit-sets {split}: its images are {hw}, the export {tuple(img_hw)}: drop --img-size '
                         'or make them agree')
    return torch.stack([torch.as_tensor(s['ego2img'], dtype=torch.float32) for s in samples])


def export_cli(cfg, model, args, **provenance):
    """tools/export.py for a camera detection model: sample, (baked hit sets,) prepare, export."""
    sample = export_sample(cfg, model, args.batch, args.img_size)
    if args.hit_sets:  # the deployed rig's calibrations; the sample takes the first of them
        cal = split_calibrations(cfg, args.hit_sets, sample['img'].shape[-2:])
        sample['ego2img'] = cal[:1].repeat(args.batch, 1, 1, 1)
        margin = {} if args.hit_margin is None else dict(margin=args.hit_margin)
        prepare_for_export(model, cal, sample['img'].shape[-2:], **margin)
    else:
        if args.hit_margin is not None:
            raise UsageError('--hit-margin needs --hit-sets SPLIT')
        prepare_for_export(model)
    provenance['tracker'] = cfg.to_dict()['model'].get('history_velocity')  # a streaming model's (else unused)
    return export_model(model, sample, args.out, opset=args.opset, dynamic_batch=args.dynamic_batch, **provenance)
