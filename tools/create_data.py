"""Create datasets: a synthetic nuScenes-format world, or the info cache of a nuScenes root.

    python tools/create_data.py synthetic --out data/synthetic [--version v1.0-mini] [--scenes 10]
        [--samples-per-scene 40] [--image-size 800x450] [--seed 0] [--with-depth]
    python tools/create_data.py synthetic --world offroad --stereo --out data/offroad [--baseline 0.12]
    python tools/create_data.py synthetic --world robot --environments industrial urban natural --out data/robot
        [--scenes 2 (trajectories per environment)] [--samples-per-scene 20] [--image-size 320x240]
    python tools/create_data.py nuscenes --dataroot data/nuscenes --version v1.0-mini [--out DIR]
    python tools/create_data.py gt_database --root data/indoor [--version v1.0-mini] [--split mini_train]
        [--load-dim 5] [--use-dims 0 1 2 3] [--footprint polygon|box] [--out FILE]   (ObjectInsert's database)
    python tools/create_data.py kitti_indoor --root R [--out DIR] [--val-fraction 0.2]   (KITTI-format scans)
"""
import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bevstack.cli import add_debug_flag, epilog, run, tool_main  # noqa: E402


def _image_size(text: str):
    try:
        width, height = (int(v) for v in text.lower().split('x'))
    except ValueError:
        raise argparse.ArgumentTypeError(f'--image-size {text!r}: expected WIDTHxHEIGHT, e.g. 800x450')
    if width < 16 or height < 16:
        raise argparse.ArgumentTypeError(f'--image-size {text!r}: width and height must be >= 16')
    return width, height


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog=epilog('python tools/create_data.py synthetic --out data/synthetic --scenes 4',
                                                   'python tools/create_data.py nuscenes --dataroot data/nuscenes '
                                                   '--version v1.0-mini'))
    add_debug_flag(parser)
    sub = parser.add_subparsers(dest='command', required=True)
    syn = sub.add_parser('synthetic', help='write a synthetic world in the nuScenes layout',
                         epilog=epilog('python tools/create_data.py synthetic --out data/synthetic --scenes 4'),
                         formatter_class=argparse.RawDescriptionHelpFormatter)
    syn.add_argument('--out', required=True, help='output dataroot')
    syn.add_argument('--world', choices=('driving', 'offroad', 'robot', 'indoor'), default='driving',
                     help='world kind (docs/synthetic_world.md)')
    syn.add_argument('--environments', nargs='+', default=None, choices=('industrial', 'urban', 'natural'),
                     help='robot: environment kinds (default all three)')
    syn.add_argument('--rooms', dest='scenes', type=int, default=argparse.SUPPRESS, help='indoor: rooms (= --scenes)')
    syn.add_argument('--scans-per-room', dest='samples_per_scene', type=int, default=argparse.SUPPRESS,
                     help='indoor: LiDAR scans per room (= --samples-per-scene)')
    syn.add_argument('--stereo', action='store_true', help='offroad: also write CAM_STEREO_RIGHT (the rectified pair)')
    syn.add_argument('--baseline', type=float, default=0.12, help='offroad: stereo baseline in m')
    syn.add_argument('--version', default='v1.0-mini', help='v1.0-mini, v1.0-trainval or v1.0-test')
    syn.add_argument('--scenes', type=int, default=None,
                     help='number of scenes (split in proportion; default 10); robot: trajectories per environment (2)')
    syn.add_argument('--samples-per-scene', type=int, default=40, help='2 Hz key frames per scene')
    syn.add_argument('--image-size', type=_image_size, default=None,
                     help='WIDTHxHEIGHT (default 800x450 driving, 640x480 offroad)')
    syn.add_argument('--seed', type=int, default=0, help='seed of the towns, agents and rendering')
    syn.add_argument('--split', choices=('all', 'train', 'val'), default='all',
                     help="only that split's scene names (e.g. a larger held-out val world)")
    syn.add_argument('--scene-offset', type=int, default=0,
                     help='simulate scene i as scene number OFFSET + i: with the same --seed (same towns) '
                          'a held-out world shares no scene with one made with at most OFFSET scenes')
    syn.add_argument('--with-depth', action='store_true', help='also write depth and semantic PNGs')
    syn.add_argument('--agents-per-scene', type=int, default=None, help='agents placed per scene (50)')
    syn.add_argument('--no-render', action='store_true', help='tables and map only, no sensor files')
    syn.add_argument('--workers', type=int, default=None, help='rendering processes (default: all cores)')
    syn.add_argument('--preview', action='store_true',
                     help='write DIR/preview.png: the cameras of the first key frame with GT boxes and a BEV map')
    nus = sub.add_parser('nuscenes', help='build the info cache of a nuScenes-format root',
                         epilog=epilog('python tools/create_data.py nuscenes --dataroot data/nuscenes '
                                       '--version v1.0-trainval'),
                         formatter_class=argparse.RawDescriptionHelpFormatter)
    nus.add_argument('--dataroot', required=True, help='folder holding VERSION/*.json, samples/, sweeps/, maps/')
    nus.add_argument('--version', required=True, help='v1.0-mini, v1.0-trainval or v1.0-test')
    nus.add_argument('--out', default=None, help='cache directory (default: the dataroot)')
    gtd = sub.add_parser('gt_database', help="IndoorBEV: the GT object database of ObjectInsert (training split)",
                         epilog=epilog('python tools/create_data.py gt_database --root data/indoor'),
                         formatter_class=argparse.RawDescriptionHelpFormatter)
    gtd.add_argument('--root', required=True, help='an IndoorBEV root (the indoor world or a kitti_indoor cache)')
    gtd.add_argument('--version', default='v1.0-mini', help='tables folder (v1.0-mini; kitti_indoor: v1.0-kitti)')
    gtd.add_argument('--split', default='mini_train', help='the training split only (kitti_indoor: kitti_train)')
    gtd.add_argument('--classes', nargs='+', default=None, help='categories kept (default: the 9 indoor classes)')
    gtd.add_argument('--load-dim', type=int, default=5, help='floats per point in the scan files (5; KITTI 4)')
    gtd.add_argument('--use-dims', type=int, nargs='+', default=[0, 1, 2, 3], help="LoadLidarPoints' use_dims")
    gtd.add_argument('--footprint', choices=('polygon', 'box'), default='polygon', help='footprint rings kept')
    gtd.add_argument('--out', default=None, help='default: ROOT/VERSION/indoor_gt_database_SPLIT.npz')
    kit = sub.add_parser('kitti_indoor', help='IndoorBEV: tables of a KITTI-format folder (velodyne/, label_2/)',
                         epilog=epilog('python tools/create_data.py kitti_indoor --root data/my_scans'),
                         formatter_class=argparse.RawDescriptionHelpFormatter)
    kit.add_argument('--root', required=True, help='folder with velodyne/*.bin and label_2/*.txt (or training/ ...)')
    kit.add_argument('--out', default=None, help='output root of the tables (default: ROOT)')
    kit.add_argument('--version', default='v1.0-kitti', help='tables folder name (v1.0-kitti)')
    kit.add_argument('--val-fraction', type=float, default=0.2,
                     help='without ImageSets/{train,val}.txt: the last fraction of the scans (by id) is kitti_val')
    for p in (syn, nus, gtd, kit):
        add_debug_flag(p)
    return parser


@tool_main
def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == 'synthetic' and args.world != 'offroad' and (args.stereo or args.baseline != 0.12):
        parser.error(f'--stereo / --baseline apply to --world offroad only (got --world {args.world})')
    if args.command == 'synthetic' and args.world != 'robot' and args.environments:
        parser.error(f'--environments applies to --world robot only (got --world {args.world})')
    if args.command == 'synthetic' and args.world == 'robot':
        from bevstack.datasets.synthetic.worlds import world_generator
        kinds = tuple(args.environments or ('industrial', 'urban', 'natural'))
        world_generator('robot')(args.out, version=args.version, environments=kinds, trajectories=args.scenes or 2,
                                 samples_per_scene=args.samples_per_scene, image_size=args.image_size or (320, 240),
                                 seed=args.seed, workers=args.workers)
    elif args.command == 'synthetic' and args.world != 'driving':
        from bevstack.datasets.synthetic.worlds import world_generator
        world_generator(args.world)(args.out, version=args.version, scenes=args.scenes or 10,
                                    samples_per_scene=args.samples_per_scene, image_size=args.image_size or (640, 480),
                                    seed=args.seed, stereo=args.stereo, baseline=args.baseline, workers=args.workers)
    elif args.command == 'synthetic':
        from bevstack.datasets.synthetic import generate_world
        generate_world(args.out, version=args.version, scenes=args.scenes or 10,
                       samples_per_scene=args.samples_per_scene, image_size=args.image_size or (800, 450),
                       seed=args.seed, with_depth=args.with_depth, render=not args.no_render,
                       agents_per_scene=args.agents_per_scene, workers=args.workers, split=args.split,
                       scene_offset=args.scene_offset)
        if args.preview and not args.no_render:
            from bevstack.datasets.synthetic.driving.preview import save_preview
            print('preview:', save_preview(args.out, args.version, Path(args.out) / 'preview.png'))
    elif args.command == 'kitti_indoor':
        from bevstack.datasets.kitti_indoor import convert_kitti_indoor
        if not 0 <= args.val_fraction < 1:
            parser.error(f'--val-fraction {args.val_fraction}: must lie in [0, 1)')
        convert_kitti_indoor(args.root, out=args.out, version=args.version, val_fraction=args.val_fraction)
    elif args.command == 'gt_database':
        from bevstack.datasets.create_object_db import create_object_database
        from bevstack.datasets.synthetic.indoor.objects import INDOOR_CLASSES
        create_object_database(args.root, version=args.version, split=args.split,
                               classes=tuple(args.classes or INDOOR_CLASSES), load_dim=args.load_dim,
                               use_dims=tuple(args.use_dims), footprint=args.footprint, out=args.out)
    else:
        try:
            from bevstack.datasets.info_cache import create_info_cache
        except ModuleNotFoundError as err:
            if err.name != 'bevstack.datasets.info_cache':
                raise
            raise SystemExit('create_data.py nuscenes: bevstack.datasets.info_cache is not in this checkout '
                             '(the info-cache builder of the dataset area); merge it first') from err
        create_info_cache(dataroot=args.dataroot, version=args.version, out_dir=args.out or args.dataroot)
    return 0


if __name__ == '__main__':
    run(main)
