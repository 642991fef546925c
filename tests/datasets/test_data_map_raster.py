"""MapRasterizer: known map elements land on the expected BEV cells, in any ego pose / BEV aug."""
import numpy as np
import pytest

from bevstack.geometry import bev_aug_matrix
from bevstack.datasets.transforms import MapRasterizer
from bevstack.datasets.transforms.bev_aug import warp_bev_raster
from data_test_utils import EGO2GLOBAL, tiny_map


def _col(y, y_min=-15.0, res=0.15):
    return (y - y_min) / res - 0.5


def _row(x, x_min=-30.0, res=0.15):
    return (x - x_min) / res - 0.5


def test_default_shape_and_known_elements():
    rast = MapRasterizer(thickness=1)
    assert rast.shape == (400, 200)
    masks = rast.rasterize(tiny_map(), EGO2GLOBAL)
    assert masks.shape == (3, 400, 200) and masks.dtype == np.uint8
    divider, crossing, boundary = masks
    # divider at ego y = -3.04 for every row (x in [-30, 30]); nothing far from it
    c = _col(-3.04)
    assert divider[:, int(np.floor(c)):int(np.ceil(c)) + 1].any(axis=1).all()
    assert divider[:, :int(c) - 2].sum() == 0 and divider[:, int(c) + 3:].sum() == 0
    # ped crossing fills ego x in [10, 14], y in [-2, 2]
    r0, r1, c0, c1 = _row(10), _row(14), _col(-2), _col(2)
    assert crossing[int(r0) + 1:int(r1), int(c0) + 1:int(c1)].all()
    # cv2 fills the outline too: at most one extra cell on each side
    assert (r1 - r0) * (c1 - c0) <= crossing.sum() <= (r1 - r0 + 2) * (c1 - c0 + 2)
    assert crossing[:int(r0) - 1].sum() == 0 and crossing[int(r1) + 2:].sum() == 0
    # boundary: the road edges at ego y = +-5, not the clipped patch ends
    for y in (-5.0, 5.0):
        assert boundary[:, int(round(_col(y)))].all()
    assert boundary[:, int(_col(-4)):int(_col(4))].sum() == 0
    assert set(np.flatnonzero(boundary[0])) <= {65, 66, 67, 132, 133, 134}


def test_line_width_and_resolution_are_configurable():
    thin = MapRasterizer(thickness=1, classes=('divider',)).rasterize(tiny_map(), EGO2GLOBAL)
    thick = MapRasterizer(thickness=3, classes=('divider',)).rasterize(tiny_map(), EGO2GLOBAL)
    assert thick.sum() == 5 * thin.sum() == 5 * 400  # 5 px wide, one cell per row
    coarse = MapRasterizer(bev_range=(-50, -50, 50, 50), resolution=0.5, classes=('divider',))
    assert coarse.rasterize(tiny_map(), EGO2GLOBAL).shape == (1, 200, 200)


@pytest.mark.parametrize('aug', [bev_aug_matrix(flip_y=True), bev_aug_matrix(flip_x=True),
                                 bev_aug_matrix(rotation=np.pi / 2),
                                 bev_aug_matrix(rotation=-np.pi / 2, flip_x=True)])
def test_drawing_in_augmented_frame_equals_warping(aug):
    rast = MapRasterizer(bev_range=(-15, -15, 15, 15), resolution=0.15, thickness=3)
    plain = rast.rasterize(tiny_map(), EGO2GLOBAL)
    drawn = rast.rasterize(tiny_map(), EGO2GLOBAL, bev_aug=aug)
    warped = warp_bev_raster(plain, aug, rast.bev_range, rast.resolution)
    for cls in range(3):
        inter = np.logical_and(drawn[cls], warped[cls]).sum()
        union = np.logical_or(drawn[cls], warped[cls]).sum()
        assert union > 0 and inter / union > 0.9, (cls, inter, union)


def test_unknown_class_or_layer_lists_valid_ones():
    with pytest.raises(ValueError, match=r"unknown map class.*'lanes'.*valid classes.*divider"):
        MapRasterizer(classes=('lanes',))
    with pytest.raises(ValueError, match=r"unknown map layer.*lane_dividr.*valid layers.*lane_divider"):
        MapRasterizer(classes=('divider',), class_layers=dict(divider=('lane_dividr',)))


def test_missing_map_file_says_what_to_do(tmp_path):
    rast = MapRasterizer()
    results = dict(data_root=str(tmp_path), location='boston-seaport', ego2global=EGO2GLOBAL)
    with pytest.raises(Exception, match=r'boston-seaport\.json.*does not exist.*create_data.py'):
        rast(results)
