"""The checked sample readers: a cut JPEG / PNG or a short point file never decodes silently."""
import os
import shutil

import cv2
import numpy as np
import pytest

from bevstack.datasets import SampleLoadError
from bevstack.datasets.file_io import read_image, read_png, read_png16, read_points
from bevstack.datasets.info_cache import create_info_cache
from bevstack.registry import DATASETS

TOKEN = 'tok-7f3a'


def _jpeg(path, h=48, w=64):
    rng = np.random.default_rng(0)
    cv2.imwrite(str(path), rng.integers(0, 255, (h, w, 3), dtype=np.uint8))
    return path


def _cut(path, fraction=0.7):
    data = path.read_bytes()
    path.write_bytes(data[:int(len(data) * fraction)])


def test_whole_files_read_back_exactly(tmp_path):
    img = _jpeg(tmp_path / 'a.jpg')
    assert read_image(str(img), TOKEN, (48, 64)).shape == (48, 64, 3)
    depth = (np.arange(12 * 10, dtype=np.uint16).reshape(12, 10) * 500)
    cv2.imwrite(str(tmp_path / 'd.png'), depth)
    np.testing.assert_array_equal(read_png16(str(tmp_path / 'd.png'), TOKEN), depth)
    label = np.arange(12 * 10, dtype=np.uint8).reshape(12, 10)
    cv2.imwrite(str(tmp_path / 'l.png'), label)
    np.testing.assert_array_equal(read_png(str(tmp_path / 'l.png'), TOKEN), label)
    pts = np.arange(15, dtype=np.float32)
    pts.tofile(tmp_path / 'p.pcd.bin')
    np.testing.assert_array_equal(read_points(str(tmp_path / 'p.pcd.bin'), TOKEN), pts.reshape(3, 5))


def test_truncated_jpeg_names_file_and_token(tmp_path):
    path = _jpeg(tmp_path / 'cam.jpg')
    _cut(path)
    assert cv2.imread(str(path)) is not None  # what the old reader trained on: a grey-filled image
    with pytest.raises(SampleLoadError, match=r'cam\.jpg of sample tok-7f3a is a truncated JPEG') as info:
        read_image(str(path), TOKEN)
    assert info.value.path == str(path) and info.value.sample_token == TOKEN


def test_truncated_png_names_file_and_token(tmp_path):
    path = tmp_path / 'depth.png'
    cv2.imwrite(str(path), np.random.default_rng(1).integers(0, 60000, (40, 40), dtype=np.uint16))
    _cut(path, 0.8)
    with pytest.raises(SampleLoadError, match=r'depth\.png of sample tok-7f3a is a truncated PNG'):
        read_png16(str(path), TOKEN)
    with pytest.raises(SampleLoadError, match=r'depth\.png of sample tok-7f3a is a truncated PNG'):
        read_image(str(path), TOKEN)


def test_short_point_file_names_file_size_and_stride(tmp_path):
    path = tmp_path / 'lidar.pcd.bin'
    np.zeros(5 * 4 + 3, np.float32).tofile(path)
    with pytest.raises(SampleLoadError, match=r'lidar\.pcd\.bin of sample tok-7f3a is 92 bytes, not a '
                                              r'multiple of the point stride 20 bytes'):
        read_points(str(path), TOKEN)


@pytest.fixture
def damaged_world(synthetic_root, tmp_path):
    """A copy of the tiny world whose first mini_train sample has a cut CAM_FRONT JPEG."""
    root = tmp_path / 'world'
    shutil.copytree(synthetic_root, root, ignore=shutil.ignore_patterns('*.npz'))
    info = create_info_cache(str(root), 'v1.0-mini', verbose=False)
    return root, info


def test_dataset_raises_or_skips_a_cut_image(damaged_world, synthetic_dataset_cfg):
    root, info = damaged_world
    cfg = dict(synthetic_dataset_cfg, data_root=str(root), info_path=info)
    ds = DATASETS.build(cfg)
    first = ds.infos[0]
    _cut(root / first['cams']['CAM_FRONT']['data_path'])
    with pytest.raises(SampleLoadError, match=rf"CAM_FRONT.*of sample {first['token']} is a truncated JPEG"):
        ds[0]
    skipping = DATASETS.build(dict(cfg, skip_bad_samples=True))
    with pytest.warns(UserWarning, match=first['token']):
        sample = skipping[0]
    assert sample['meta']['sample_token'] == ds.infos[1]['token']
    assert list(skipping.skipped) == [first['token']]


def test_checked_read_equals_cv2_imread(tmp_path):
    """The check reads the bytes once and cv2 decodes them from memory: the same pixels."""
    path = _jpeg(tmp_path / 'big.jpg', 450, 800)
    assert os.path.getsize(path) > 10000
    img = read_image(str(path), TOKEN, (450, 800))
    np.testing.assert_array_equal(img, cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB))
