"""Print the merged config of a file: ``python tools/print_config.py CONFIG [--cfg-options k=v ...]``."""
import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bevstack.config import Config, ConfigError, parse_cfg_options  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('config', help='path to a Python config file')
    parser.add_argument('--cfg-options', nargs='+', default=[], metavar='KEY=VALUE',
                        help="override keys, e.g. model.img_backbone.depth=18 'a.b.0.c=[1,2]'")
    args = parser.parse_args(argv)
    try:
        cfg = Config.fromfile(args.config, import_custom=False)
        cfg.merge_from_dict(parse_cfg_options(args.cfg_options))
    except (ConfigError, ImportError) as err:
        print(f'error: {err}', file=sys.stderr)
        return 2
    print(f'# config: {cfg.filename}')
    print(cfg.pretty_text, end='')
    return 0


if __name__ == '__main__':
    sys.exit(main())
