"""Semantic + elevation BEV labels per key frame (issue 24 section 2, seed 000 Sec. III-A).

    python tools/create_bev_labels.py --dataroot D --version V [--range 20] [--res 0.1] [--z-range 3]
        [--gap 1.5] [--min-points 3] [--smooth 3] [--voxel 0.05] [--class-map FILE] [--unmapped error|ignore]

Writes D/bev_labels/<sample_token>.npz (semantic uint8, 255 = ignore; elev_max_ground, elev_min_ground,
ceiling float32 in m relative to the camera height, NaN = invalid; count) and D/bev_labels/preview/*.png.
"""
import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bevstack.cli import add_debug_flag, epilog, run, tool_main  # noqa: E402


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=epilog('python tools/create_bev_labels.py --dataroot data/robot --version v1.0-mini'))
    p.add_argument('--dataroot', required=True, help='a robot world (tools/create_data.py synthetic --world robot)')
    p.add_argument('--version', required=True, help='its table version, e.g. v1.0-mini')
    p.add_argument('--range', type=float, default=20.0, help='square side around the ego (m)')
    p.add_argument('--res', type=float, default=0.1, help='cell size (m)')
    p.add_argument('--z-range', type=float, default=3.0, help='|z| kept around the camera (m)')
    p.add_argument('--gap', type=float, default=1.5, help='ground / ceiling gap (m); strictly greater counts')
    p.add_argument('--min-points', type=int, default=3, help='points for a valid cell')
    p.add_argument('--smooth', type=int, default=3, help='k x k mode filter of the semantics (1 = none)')
    p.add_argument('--voxel', type=float, default=0.05, help='voxel downsampling size (m)')
    p.add_argument('--class-map', default=None, help='raw id -> cluster JSON (default DATAROOT/class_map.json)')
    p.add_argument('--unmapped', choices=('error', 'ignore'), default='error',
                   help='raw ids absent from the class map: error (list them) or ignore (label 255, counted)')
    p.add_argument('--scenes', nargs='+', default=None, help='only these scene (trajectory) names')
    p.add_argument('--out', default=None, help='output folder (default DATAROOT/bev_labels)')
    p.add_argument('--no-preview', action='store_true', help='skip the PNG previews')
    add_debug_flag(p)
    return p


@tool_main
def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from bevstack.datasets.bev_labels import LabelConfig, generate_bev_labels
    cfg = LabelConfig(range=args.range, res=args.res, z_range=args.z_range, gap=args.gap, min_points=args.min_points,
                      smooth=args.smooth, voxel=args.voxel, unmapped=args.unmapped)
    stats = generate_bev_labels(args.dataroot, args.version, cfg, class_map=args.class_map, out=args.out,
                                scenes=args.scenes, previews=not args.no_preview)
    print(f"bev labels: {stats['frames']} key frames, {stats['valid_cells']} valid cells, "
          f"{stats['invalid_depth']} of {stats['pixels']} pixels with invalid depth, {stats['unmapped']} unmapped")
    if stats['unobserved_ground_cells']:
        share = stats['unobserved_ground_cells'] / max(stats['valid_cells'], 1)
        print(f"bev labels: {stats['unobserved_ground_cells']} valid cells ({share:.1%}) hold only points more than "
              f"--gap {args.gap} m above the lowest point beside them (an overhang seen, its ground not): labelled by "
              f"the rule as obstacles at that height; more key frames or a denser depth image observe their ground")
    return 0


if __name__ == '__main__':
    run(main)
