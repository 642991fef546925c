"""Raw semantic ids of the robot world (~20 classes, as in a TartanGround-style simulator) and their
navigability clusters (seed 000 Sec. III-A: navigable_flat, navigable_rough, ambiguous_vegetation,
plus nonnavigable_static / nonnavigable_dynamic).  Written to DATAROOT/class_map.json."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

CLUSTERS = ('navigable_flat', 'navigable_rough', 'ambiguous_vegetation', 'nonnavigable_static',
            'nonnavigable_dynamic')
IGNORE = 255

# raw id: (name, cluster name or None = ignored, RGB colour, LiDAR intensity); 0 is the sky (no depth)
RAW_CLASSES = {
    0: ('sky', None, (0, 0, 0), 0),
    1: ('asphalt', 'navigable_flat', (70, 70, 74), 12),
    2: ('concrete', 'navigable_flat', (150, 148, 140), 40),
    3: ('sidewalk', 'navigable_flat', (172, 160, 150), 45),
    4: ('dirt_path', 'navigable_flat', (140, 108, 76), 30),
    5: ('ramp', 'navigable_flat', (120, 124, 130), 55),
    6: ('gravel', 'navigable_rough', (158, 152, 140), 45),
    7: ('grass', 'navigable_rough', (80, 124, 54), 14),
    8: ('rubble', 'navigable_rough', (128, 116, 104), 50),
    9: ('step', 'navigable_rough', (160, 136, 110), 42),
    10: ('tall_grass', 'ambiguous_vegetation', (108, 140, 60), 10),
    11: ('bush', 'ambiguous_vegetation', (52, 96, 44), 10),
    12: ('trunk', 'nonnavigable_static', (92, 66, 44), 25),
    13: ('foliage', 'nonnavigable_static', (44, 88, 38), 9),
    14: ('rock', 'nonnavigable_static', (120, 116, 110), 50),
    15: ('log', 'nonnavigable_static', (104, 80, 56), 28),
    16: ('building', 'nonnavigable_static', (168, 120, 96), 60),
    17: ('container', 'nonnavigable_static', (60, 110, 150), 70),
    18: ('table', 'nonnavigable_static', (150, 100, 60), 35),
    19: ('bridge', 'nonnavigable_static', (130, 130, 136), 65),
    20: ('pole', 'nonnavigable_static', (90, 90, 96), 80),
    21: ('vehicle', 'nonnavigable_dynamic', (180, 40, 40), 90),
    22: ('person', 'nonnavigable_dynamic', (200, 160, 120), 20),
}
ID = {name: raw for raw, (name, *_rest) in RAW_CLASSES.items()}

PALETTE = np.zeros((256, 3))
INTENSITY = np.zeros(256)
for _raw, (_name, _cluster, _rgb, _inten) in RAW_CLASSES.items():
    PALETTE[_raw], INTENSITY[_raw] = _rgb, _inten


def class_map_record() -> dict:
    """The JSON record of class_map.json: clusters in order, raw id -> name and cluster (null = ignored)."""
    return {'clusters': list(CLUSTERS), 'ignore_index': IGNORE,
            'raw': {str(raw): {'name': name, 'cluster': cluster} for raw, (name, cluster, *_r) in RAW_CLASSES.items()}}


def write_class_map(root) -> Path:
    path = Path(root) / 'class_map.json'
    path.write_text(json.dumps(class_map_record(), indent=1))
    return path


def cluster_lut() -> np.ndarray:
    """(256,) uint8 raw id -> cluster index (255 for the sky)."""
    lut = np.full(256, IGNORE, dtype=np.uint8)
    for raw, (_name, cluster, *_r) in RAW_CLASSES.items():
        if cluster is not None:
            lut[raw] = CLUSTERS.index(cluster)
    return lut
