"""The rendering core every synthetic world shares: primitives and terrain ray casting, cameras,
rigs, LiDAR patterns, image files and the nuScenes tables (see docs/synthetic_world.md)."""
