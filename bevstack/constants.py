"""Names shared by data, models and metrics: nuScenes classes, attributes, cameras, map layers."""

# The 10 classes of the nuScenes detection benchmark (detection_cvpr_2019), in the devkit's order.
DETECTION_CLASSES = ('car', 'truck', 'bus', 'trailer', 'construction_vehicle', 'pedestrian',
                     'motorcycle', 'bicycle', 'traffic_cone', 'barrier')

# The 8 nuScenes attributes, in the order used for attribute label indices.
ATTRIBUTES = ('vehicle.moving', 'vehicle.parked', 'vehicle.stopped', 'cycle.with_rider',
              'cycle.without_rider', 'pedestrian.moving', 'pedestrian.standing',
              'pedestrian.sitting_lying_down')

# Attribute a class gets when nothing better is known (as in mmdet3d's nuScenes formatting);
# '' means the class has no attribute (cones, barriers).
DEFAULT_ATTRIBUTE = {
    'car': 'vehicle.parked', 'truck': 'vehicle.parked', 'bus': 'vehicle.moving',
    'trailer': 'vehicle.parked', 'construction_vehicle': 'vehicle.parked',
    'pedestrian': 'pedestrian.moving', 'motorcycle': 'cycle.without_rider',
    'bicycle': 'cycle.without_rider', 'traffic_cone': '', 'barrier': '',
}

# nuScenes general category -> detection class (nuscenes/eval/detection/utils.py semantics).
CATEGORY_TO_DETECTION = {
    'movable_object.barrier': 'barrier',
    'vehicle.bicycle': 'bicycle',
    'vehicle.bus.bendy': 'bus',
    'vehicle.bus.rigid': 'bus',
    'vehicle.car': 'car',
    'vehicle.construction': 'construction_vehicle',
    'vehicle.motorcycle': 'motorcycle',
    'human.pedestrian.adult': 'pedestrian',
    'human.pedestrian.child': 'pedestrian',
    'human.pedestrian.construction_worker': 'pedestrian',
    'human.pedestrian.police_officer': 'pedestrian',
    'movable_object.trafficcone': 'traffic_cone',
    'vehicle.trailer': 'trailer',
    'vehicle.truck': 'truck',
}

CAMERAS = ('CAM_FRONT', 'CAM_FRONT_RIGHT', 'CAM_FRONT_LEFT', 'CAM_BACK', 'CAM_BACK_LEFT',
           'CAM_BACK_RIGHT')
LIDAR = 'LIDAR_TOP'

# BEV map-segmentation classes (HDMapNet / BEVerse protocol) and the map-expansion layers
# each is drawn from.
MAP_CLASSES = ('divider', 'ped_crossing', 'boundary')
MAP_CLASS_LAYERS = {
    'divider': ('lane_divider', 'road_divider'),
    'ped_crossing': ('ped_crossing',),
    'boundary': ('road_segment', 'lane'),  # contours of the drivable surface
}

MAP_LOCATIONS = ('singapore-onenorth', 'singapore-hollandvillage', 'singapore-queenstown',
                 'boston-seaport')

KEYFRAME_HZ = 2  # nuScenes annotates key frames at 2 Hz
