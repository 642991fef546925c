"""Model utilities: the box code and Hungarian matching (heads) and shared helpers."""
from .box_coder import CODE_SIZE, decode_boxes, denormalize_centers, encode_boxes, normalize_centers
from .hungarian import HungarianAssigner3D, hungarian_match
