"""Export a config's model to ONNX: ``python tools/export.py CONFIG [CKPT] --out DIR``.

Writes ``DIR/model.onnx`` and ``DIR/export.json`` (provenance, input / output names, shapes and dtypes,
opset, versions, the export-time onnxruntime parity). What the graph takes and returns is the model
family's, picked by the config's ``model.type`` (bevstack/deploy/families.py): the camera detection
models take ``img`` (B, N_cam, 3, H, W) normalised and ``ego2img`` and return the decoded fixed-size
predictions with a ``valid`` mask (a temporal config in streaming form, plus ``DIR/motion.onnx``); the
semantic/elevation model returns its BEV maps, the drivable segmenter its labels. Without CKPT pass
``--random-weights SEED``. docs/deployment.md.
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
    p.add_argument('--img-size', type=int, nargs=2, metavar=('H', 'W'),
                   help='input size (default: the config img_size / img_wh; the semelev configs need it)')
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


@tool_main
def main(argv=None) -> int:
    register_builtins()
    args = parse_args(argv)
    from bevstack.deploy import ExportError, file_sha256
    from bevstack.deploy.families import family_module
    from bevstack.deploy.manifest import text_sha256
    if (args.checkpoint is None) == (args.random_weights is None):
        raise UsageError('pass a checkpoint or --random-weights SEED (exactly one)')
    cfg = load_config(args.config, args.cfg_options)
    try:
        family = family_module(str((cfg.to_dict().get('model') or {}).get('type')), args.config)
    except NotImplementedError as err:
        raise ExportError(str(err)) from err
    if args.random_weights is not None:
        torch.manual_seed(args.random_weights)
    model = build_model(cfg.get('model'))
    if args.checkpoint:
        load_model_weights(model, load_checkpoint(args.checkpoint, 'cpu'), strict=True, source=args.checkpoint)
    provenance = dict(
        config=os.path.abspath(args.config), config_sha256=file_sha256(args.config),
        model_sha256=text_sha256(json.dumps(cfg.to_dict().get('model'), sort_keys=True, default=str)),
        checkpoint=os.path.abspath(args.checkpoint) if args.checkpoint else None,
        checkpoint_sha256=file_sha256(args.checkpoint) if args.checkpoint else None,
        extra=dict(random_weights_seed=args.random_weights, cfg_options=list(args.cfg_options)))
    try:  # the family's own sample and export (bevstack/deploy/families.py)
        manifest = family.export_cli(cfg, model, args, **provenance)
    except NotImplementedError as err:  # a part without a tensor-only path: the message names it
        raise ExportError(str(err)) from err
    path = os.path.join(args.out, 'model.onnx')
    print(f'wrote {path} ({os.path.getsize(path) / 2 ** 20:.1f} MiB) and {os.path.join(args.out, "export.json")}')
    print(json.dumps(dict(onnx=path, inputs=manifest.inputs, outputs=manifest.outputs, parity=manifest.parity)))
    return 0


if __name__ == '__main__':
    run(main)
