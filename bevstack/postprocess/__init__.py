"""Non-learned steps after a model (POSTPROCESSORS registry): stereo depth, depth-based
non-drivable rejection (RANSAC plane), drivable contour + B-spline (docs/drivable.md)."""
from .contour import DrivableContour
from .plane_rejection import DepthPlaneRejection, fit_plane_ransac
from .stereo import StereoDepth, back_project

__all__ = ['StereoDepth', 'back_project', 'DepthPlaneRejection', 'fit_plane_ransac', 'DrivableContour']
