"""OffroadSegDataset and its transforms on a tiny off-road world; bad-input errors (issue 25 s. 6)."""
import json
import os

import cv2
import numpy as np
import pytest

from bevstack.datasets import OffroadSegDataset, SampleLoadError, label_counts
from bevstack.datasets.offroad_seg import seg_collate

PIPE = [dict(type='LoadDrivableSample', depth_source='gt'), dict(type='SegResize', size=(64, 48)),
        dict(type='FormatSegSample')]


@pytest.fixture(scope='module')
def tiny_offroad(tmp_path_factory):
    pytest.importorskip('nuscenes')
    from bevstack.datasets.synthetic.offroad import generate_offroad_world
    return str(generate_offroad_world(tmp_path_factory.mktemp('offroad_seg'), scenes=2, samples_per_scene=2,
                                      image_size=(96, 64), seed=1, progress=False, workers=1))


def test_samples_carry_image_labels_depth_and_scaled_intrinsics(tiny_offroad):
    ds = OffroadSegDataset(tiny_offroad, split='mini_train', pipeline=PIPE)
    assert len(ds) == 2 and ds.infos[0]['baseline'] == pytest.approx(0.12)
    batch = seg_collate([ds[0], ds[1]])
    assert batch['img'].shape == (2, 3, 48, 64) and batch['gt_seg'].shape == (2, 48, 64)
    assert batch['depth'].shape == (2, 48, 64) and (batch['depth'] > 0).float().mean() > 0.3
    assert set(np.unique(batch['gt_seg'].numpy())) <= {0, 1, 2, 255}
    k = ds.infos[0]['intrinsic']
    assert batch['intrinsic'][0, 0, 0].item() == pytest.approx(k[0, 0] * 64 / 96, rel=1e-5)
    assert batch['metas'][0]['subset'] in ('flat', 'nondrivable')
    val = OffroadSegDataset(tiny_offroad, split='mini_val', pipeline=PIPE)
    assert {r['subset'] for r in ds.infos} | {r['subset'] for r in val.infos} == {'flat', 'nondrivable'}


def test_label_counts_are_cached_and_sgbm_depth_loads(tiny_offroad):
    counts = label_counts(tiny_offroad, 'v1.0-mini', 'mini_train')
    assert len(counts) == 3 and counts[0] > counts[1] > 0 and counts[2] > 0
    cache = os.path.join(tiny_offroad, 'bevstack_label_counts_v1.0-mini_mini_train.json')
    assert json.load(open(cache))['counts'] == counts
    ds = OffroadSegDataset(tiny_offroad, split='mini_train',
                           pipeline=[dict(type='LoadDrivableSample', depth_source='sgbm',
                                          stereo=dict(num_disparities=16, block_size=5))])
    out = ds[0]
    assert out['depth'].shape == (64, 96) and (out['depth'] >= 0).all()


def test_bad_labels_and_depth_name_the_file_and_sample(tiny_offroad, tmp_path):
    import shutil
    root = tmp_path / 'copy'
    shutil.copytree(tiny_offroad, root)
    ds = OffroadSegDataset(str(root), split='mini_train', pipeline=PIPE)
    rec = ds.infos[0]
    lab_path = root / rec['label_path']
    lab = cv2.imread(str(lab_path), cv2.IMREAD_UNCHANGED)
    lab[0, :3] = (7, 9, 7)
    cv2.imwrite(str(lab_path), lab)
    with pytest.raises(SampleLoadError, match=r'values \[7, 9\] outside.*') as err:
        ds[0]
    assert rec['token'] in str(err.value)
    cv2.imwrite(str(lab_path), np.zeros((10, 10), np.uint8))
    with pytest.raises(SampleLoadError, match=r'label .* is \(10, 10\) but the image .* is \(64, 96\)'):
        ds[0]
    depth_path = root / ds.infos[1]['depth_path']
    cv2.imwrite(str(depth_path), np.zeros((5, 5), np.uint16))
    with pytest.raises(SampleLoadError, match=r'depth .* is \(5, 5\)'):
        ds[1]


def test_cut_label_png_fails_through_the_pipeline_naming_file_and_sample(tiny_offroad, tmp_path):
    """A label PNG cut short (a copy interrupted mid-file) must not decode silently: the shared
    reader (datasets/file_io.py) sees no IEND chunk; a missing or 8-bit depth PNG names the file too."""
    import shutil
    root = tmp_path / 'cut'
    shutil.copytree(tiny_offroad, root)
    ds = OffroadSegDataset(str(root), split='mini_train', pipeline=PIPE)
    rec = ds.infos[0]
    lab_path = root / rec['label_path']
    data = lab_path.read_bytes()
    lab_path.write_bytes(data[:int(len(data) * 0.6)])
    with pytest.raises(SampleLoadError, match=r'is a truncated PNG') as err:
        ds[0]
    assert rec['label_path'] in str(err.value) and rec['token'] in str(err.value)
    assert err.value.path == str(lab_path)
    depth_path = root / ds.infos[1]['depth_path']
    cv2.imwrite(str(depth_path), np.zeros((64, 96), np.uint8))
    with pytest.raises(SampleLoadError, match=r'expected a single-channel uint16 PNG') as err:
        ds[1]
    assert ds.infos[1]['token'] in str(err.value)
    depth_path.unlink()
    with pytest.raises(SampleLoadError, match=r'does not exist') as err:
        ds[1]
    assert str(depth_path) in str(err.value)
