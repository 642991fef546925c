"""Per-class constants of the synthetic world: nuScenes categories, sizes, colours, motion."""
from __future__ import annotations

import numpy as np

from bevstack.constants import DETECTION_CLASSES

from ..core.tables import CLASS_CATEGORY, CYCLES, VEHICLES  # noqa: F401

# Mean box sizes (w, l, h) in metres: nuScenes train-set class means (as used for anchors by
# mmdet3d's nuScenes configs).
CLASS_SIZE = np.array([
    [1.95, 4.62, 1.73],   # car
    [2.51, 6.93, 2.84],   # truck
    [2.94, 11.19, 3.47],  # bus
    [2.90, 12.29, 3.87],  # trailer
    [2.73, 6.37, 3.19],   # construction_vehicle
    [0.67, 0.73, 1.77],   # pedestrian
    [0.77, 2.11, 1.47],   # motorcycle
    [0.61, 1.70, 1.30],   # bicycle
    [0.41, 0.41, 1.07],   # traffic_cone
    [2.49, 0.48, 0.99],   # barrier
])

# Body colour (RGB 0-255) per class: distinct hues so classes can be told apart from pixels.
CLASS_COLOR = np.array([
    [40, 80, 220],    # car: blue
    [200, 40, 40],    # truck: red
    [235, 205, 30],   # bus: yellow
    [110, 70, 160],   # trailer: purple
    [245, 140, 20],   # construction_vehicle: orange
    [225, 50, 190],   # pedestrian: magenta
    [40, 180, 60],    # motorcycle: green
    [30, 195, 215],   # bicycle: cyan
    [250, 95, 120],   # traffic_cone: pink-red (white band near the top)
    [235, 235, 235],  # barrier: white (red band at the top)
], dtype=np.float64)
BUILDING_COLOR = np.array([150, 140, 130], dtype=np.float64)

# LiDAR intensity returned by each class (0-255 like nuScenes), buildings last.
CLASS_INTENSITY = np.array([40, 35, 45, 30, 50, 12, 25, 20, 90, 80, 8], dtype=np.float64)

# Share of each class in a scene's agents (sums to 1) and the share of those that move.
CLASS_SHARE = np.array([0.32, 0.06, 0.04, 0.04, 0.04, 0.20, 0.04, 0.06, 0.12, 0.08])
MOVING_SHARE = np.array([0.75, 0.6, 0.8, 0.0, 0.0, 0.8, 0.7, 0.7, 0.0, 0.0])
CRUISE_SPEED = np.array([[7, 11], [6, 9], [5, 8], [0, 0], [0, 0], [1.0, 1.6], [7, 11],
                         [3.5, 5.5], [0, 0], [0, 0]], dtype=np.float64)  # m/s ranges
TURN_SPEED = np.array([4.5, 3.5, 3.0, 3.0, 3.0, 1.6, 4.5, 3.5, 0, 0])
STATIC_ONLY = {'trailer', 'construction_vehicle', 'traffic_cone', 'barrier'}


def class_index(name: str) -> int:
    return DETECTION_CLASSES.index(name)


def agent_counts(total: int, rng) -> np.ndarray:
    """Agents per class for one scene: at least one of every class, the rest by CLASS_SHARE."""
    n_cls = len(DETECTION_CLASSES)
    total = max(int(total), n_cls)
    counts = np.ones(n_cls, dtype=np.int64)
    counts += rng.multinomial(total - n_cls, CLASS_SHARE)
    return counts
