"""Print the merged config of a file with every ``ref(...)`` resolved.

    python tools/print_config.py configs/quantify/quantify_r18_synthetic_tiny.py --cfg-options pc_range=[-40,-40,-1,40,40,3]
    python tools/print_config.py CONFIG --refs    # also list which keys refer to which
"""
import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bevstack.cli import add_debug_flag, epilog, load_config, run, tool_main  # noqa: E402


@tool_main
def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=epilog('python tools/print_config.py configs/quantify/quantify_r18_synthetic_tiny.py '
                      '--cfg-options optimizer.lr=1e-4'))
    parser.add_argument('config', help='path to a Python config file')
    parser.add_argument('--cfg-options', nargs='+', default=[], metavar='KEY=VALUE',
                        help="override keys, e.g. model.img_backbone.depth=18 'a.b.0.c=[1,2]'; "
                             '+KEY=VALUE adds a key the config does not have')
    parser.add_argument('--refs', action='store_true',
                        help='after the config, list each key that refers to another (ref(...))')
    add_debug_flag(parser)
    args = parser.parse_args(argv)
    cfg = load_config(args.config, args.cfg_options, import_custom=False)
    print(f'# config: {cfg.filename} (references resolved)')
    print(cfg.pretty_text, end='')
    if args.refs:
        print('# references:')
        for key, target in cfg.references():
            print(f'#   {key} = {target}')
    return 0


if __name__ == '__main__':
    run(main)
