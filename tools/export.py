"""Export a config's model to ONNX: ``python tools/export.py CONFIG [CKPT] --out DIR``.

Writes ``DIR/model.onnx`` (inputs ``img`` (B, N_cam, 3, H, W) normalised and ``ego2img`` (B, N_cam, 4, 4);
outputs the decoded fixed-size predictions with a ``valid`` mask) and ``DIR/export.json`` (provenance,
input / output names, shapes and dtypes, opset, versions, the export-time onnxruntime parity).
A temporal (streaming) config also takes the history state as inputs and returns this frame's, and
writes ``DIR/motion.onnx`` (the heads after the tracker). Without CKPT pass ``--random-weights SEED``.
docs/deployment.md.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import torch  # noqa: E402

from bevstack.cli import add_debug_flag, epilog, load_config, run, tool_main  # noqa: E402
from bevstack.engine import build_model, load_checkpoint, load_model_weights  # noqa: E402
from bevstack.engine.build import register_builtins  # noqa: E402
from bevstack.errors import UsageError  # noqa: E402


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=epilog('python tools/export.py configs/quantify/quantify_r18_synthetic_tiny.py '
                                              'work_dirs/demo/latest.pth --out work_dirs/demo/onnx'))
    p.add_argument('config', help='the model config (configs/...py)')
    p.add_argument('checkpoint', nargs='?', help='a checkpoint of this config (tools/train.py)')
    p.add_argument('--out', required=True, help='output folder for model.onnx and export.json')
    p.add_argument('--opset', type=int, help='ONNX opset (default 17; 20 for a streaming temporal model)')
    p.add_argument('--batch', type=int, default=1, help='batch size of the traced graph (default 1)')
    p.add_argument('--dynamic-batch', action='store_true', help='mark the batch axis dynamic')
    p.add_argument('--img-size', type=int, nargs=2, metavar=('H', 'W'), help='input size (default: the config img_size)')
    p.add_argument('--random-weights', type=int, metavar='SEED', help='export a randomly initialised model (no CKPT)')
    p.add_argument('--hit-sets', metavar='SPLIT', help="bake the spatial cross-attention's per-camera query sets "
                   'from the calibrations (ego2img) of this data split of the config (e.g. val): the graph samples '
                   'only those queries and refuses inputs whose cameras see others (docs/deployment.md); default: '
                   'every query sampled, any calibration')
    p.add_argument('--hit-margin', type=float, default=None,
                   help='grow the baked hit sets by this fraction of the image on every side (default 0.05)')
    p.add_argument('--cfg-options', nargs='+', default=[], metavar='KEY=VALUE',
                   help='override config keys, e.g. model.heads.det.num_query=100')
    add_debug_flag(p)
    return p.parse_args(argv)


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


@tool_main
def main(argv=None) -> int:
    register_builtins()
    args = parse_args(argv)
    from bevstack.deploy import ExportError, file_sha256, prepare_for_export, export_model
    from bevstack.deploy.manifest import text_sha256
    if (args.checkpoint is None) == (args.random_weights is None):
        raise UsageError('pass a checkpoint or --random-weights SEED (exactly one)')
    cfg = load_config(args.config, args.cfg_options)
    if args.random_weights is not None:
        torch.manual_seed(args.random_weights)
    model = build_model(cfg.get('model'))
    if args.checkpoint:
        load_model_weights(model, load_checkpoint(args.checkpoint, 'cpu'), strict=True, source=args.checkpoint)
    from bevstack.deploy.indoorbev_export import export_from_cli  # hook (export5b): IndoorBEV, returns None else
    if (code := export_from_cli(args, cfg, model)) is not None:  # hook (export5b): a LiDAR model exported
        return code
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
    provenance = dict(
        config=os.path.abspath(args.config), config_sha256=file_sha256(args.config),
        model_sha256=text_sha256(json.dumps(cfg.to_dict().get('model'), sort_keys=True, default=str)),
        checkpoint=os.path.abspath(args.checkpoint) if args.checkpoint else None,
        checkpoint_sha256=file_sha256(args.checkpoint) if args.checkpoint else None,
        extra=dict(random_weights_seed=args.random_weights, cfg_options=list(args.cfg_options)),
        tracker=cfg.to_dict()['model'].get('history_velocity'))  # a streaming model's tracker (else unused)
    try:
        manifest = export_model(model, sample, args.out, opset=args.opset, dynamic_batch=args.dynamic_batch,
                                **provenance)
    except NotImplementedError as err:  # a part without a tensor-only path: the message names it
        raise ExportError(str(err)) from err
    path = os.path.join(args.out, 'model.onnx')
    print(f'wrote {path} ({os.path.getsize(path) / 2 ** 20:.1f} MiB) and {os.path.join(args.out, "export.json")}')
    print(json.dumps(dict(onnx=path, inputs=manifest.inputs, outputs=manifest.outputs, parity=manifest.parity)))
    return 0


if __name__ == '__main__':
    run(main)
