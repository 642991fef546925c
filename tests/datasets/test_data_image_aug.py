"""Image transforms: resize/crop/flip keep ego2img exact; normalise; photometric; loading errors."""
import random

import cv2
import numpy as np
import pytest

from bevstack.geometry import project_points
from bevstack.datasets import SampleLoadError
from bevstack.datasets.transforms import (LoadMultiViewImages, NormalizeImages,
                                          PhotometricDistortion, ResizeCropFlipImage)
from data_test_utils import camera_ego2img

POINT = np.array([[15.0, 2.0, 0.5]])  # ego point in front of the camera


def _dot_image():
    """A 320x180 image with a bright 3x3 dot where POINT projects."""
    ego2img = camera_ego2img()
    (u, v), = np.round(project_points(ego2img, POINT)[0]).astype(int)
    img = np.zeros((180, 320, 3), np.uint8)
    img[v - 1:v + 2, u - 1:u + 2] = 255
    return img, ego2img


@pytest.mark.parametrize('kwargs', [
    dict(final_size=(90, 160)),
    dict(final_size=(96, 160), scale_range=(1.3, 1.3), crop_x_range=(0.2, 0.2)),
    dict(final_size=(90, 160), flip_prob=1.0),
    dict(final_size=(120, 200), scale_range=(1.1, 1.1), rot_range=(0.1, 0.1), flip_prob=1.0),
])
def test_projected_point_moves_with_the_image(kwargs):
    img, ego2img = _dot_image()
    results = dict(img=[img], ego2img=ego2img[None])
    out = ResizeCropFlipImage(**kwargs)(results)
    h, w = kwargs['final_size']
    assert out['img'][0].shape == (h, w, 3) and out['img_shape'] == [(h, w)]
    uv, _ = project_points(out['ego2img'][0], POINT)
    bright = np.argwhere(out['img'][0][..., 0] > 60)  # (row, col) of the warped dot
    centre = bright.mean(axis=0)[::-1]
    assert np.linalg.norm(centre - uv[0]) < 1.0, (centre, uv)


def test_flip_mirrors_pixels_exactly():
    img = np.random.default_rng(0).integers(0, 255, (90, 160, 3), dtype=np.uint8)
    out = ResizeCropFlipImage(final_size=(90, 160), flip_prob=1.0)(
        dict(img=[img], ego2img=camera_ego2img(160, 90)[None]))
    np.testing.assert_array_equal(out['img'][0], img[:, ::-1])


def test_normalize_and_photometric():
    img = np.full((4, 5, 3), 128, np.uint8)
    out = NormalizeImages(mean=(128, 128, 128), std=(2, 2, 2))(dict(img=[img]))
    assert out['img'][0].dtype == np.float32 and np.all(out['img'][0] == 0)
    with pytest.raises(ValueError, match='mean and std need 3 values'):
        NormalizeImages(mean=(1, 2))
    rng_img = np.random.default_rng(1).integers(0, 255, (8, 8, 3), dtype=np.uint8)
    random.seed(0)
    dist = PhotometricDistortion(prob=1.0)(dict(img=[rng_img]))['img'][0]
    assert dist.dtype == np.float32 and dist.min() >= 0 and dist.max() <= 255
    assert not np.allclose(dist, rng_img)
    same = PhotometricDistortion(prob=0.0)(dict(img=[rng_img]))['img'][0]
    np.testing.assert_array_equal(same, rng_img.astype(np.float32))


def _results(tmp_path, write=True):
    path = tmp_path / 'samples' / 'CAM_FRONT' / 'a.jpg'
    path.parent.mkdir(parents=True, exist_ok=True)
    if write:
        cv2.imwrite(str(path), np.zeros((6, 8, 3), np.uint8))
    cams = {'CAM_FRONT': dict(data_path='samples/CAM_FRONT/a.jpg', width=8, height=6)}
    return dict(data_root=str(tmp_path), token='sample-tok-42', cam_names=['CAM_FRONT'],
                cams=cams), path


def test_loading_reads_rgb(tmp_path):
    results, path = _results(tmp_path)
    img = np.zeros((6, 8, 3), np.uint8)
    img[..., 2] = 200  # red in BGR
    cv2.imwrite(str(path).replace('.jpg', '.png'), img)
    results['cams']['CAM_FRONT']['data_path'] = 'samples/CAM_FRONT/a.png'
    out = LoadMultiViewImages()(results)
    assert out['img'][0].shape == (6, 8, 3) and out['img'][0][0, 0, 0] == 200


def test_missing_corrupt_or_resized_image_names_file_and_token(tmp_path):
    results, path = _results(tmp_path, write=False)
    with pytest.raises(SampleLoadError, match=r'a\.jpg.*sample-tok-42.*does not exist'):
        LoadMultiViewImages()(results)
    path.write_bytes(b'not a jpeg at all')
    with pytest.raises(SampleLoadError, match=r'a\.jpg.*sample-tok-42.*corrupt'):
        LoadMultiViewImages()(results)
    cv2.imwrite(str(path), np.zeros((10, 8, 3), np.uint8))
    with pytest.raises(SampleLoadError, match=r'a\.jpg.*sample-tok-42.*8x10.*8x6'):
        LoadMultiViewImages()(results)
