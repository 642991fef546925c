"""Sensor output of the synthetic world (camera images, LiDAR, depth)."""


def render_scenes(root, towns, scene_data, sims, image_size, with_depth, progress):
    raise NotImplementedError('camera/LiDAR rendering of the synthetic world is not built yet: '
                              'call generate_world(..., render=False) for tables and map only')
