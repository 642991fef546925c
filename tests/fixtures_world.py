"""Session fixtures of the synthetic nuScenes-format world (owned by the world/data-generator area)."""
