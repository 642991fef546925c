"""BEVMaskMetric: mask AP equals pycocotools COCOeval (segm); PQ by hand (panopticapi rules); mIoU."""
import numpy as np
import pytest

from bevstack.datasets.transforms.footprint_raster import box_rings, rasterize_rings
from bevstack.evaluation.bev_mask import BEVMaskMetric
from bevstack.evaluation.panoptic import PanopticAccumulator

CLASSES = ('a', 'b', 'c')


def _strip(*ranges, width=40):
    """(len(ranges), 1, width) masks, each True on [lo, hi)."""
    m = np.zeros((len(ranges), 1, width), bool)
    for k, (lo, hi) in enumerate(ranges):
        m[k, 0, lo:hi] = True
    return m


def test_pq_by_hand_as_the_issue_gives_it():
    gt = _strip((0, 10), (10, 20), (20, 30))
    pred = _strip((0, 8), (10, 15), (20, 29), (35, 40))  # IoU 0.8, exactly 0.5 (no match), 0.9, nothing
    acc = PanopticAccumulator(2)
    acc.add(pred, [0, 0, 1, 1], gt, [0, 0, 1])
    r = acc.compute()
    assert r['PQ_class'] == pytest.approx([0.4, 0.6]) and r['PQ'] == pytest.approx(0.5)
    assert r['RQ_class'][1] == pytest.approx(2 / 3) and r['SQ_class'] == pytest.approx([0.8, 0.9])


def test_void_leaves_the_union_and_a_mostly_void_fp_is_ignored():
    gt = _strip((20, 30))
    void = np.zeros((1, 40), bool)
    void[0, 30:40] = True  # VOID cells belong to no GT segment
    acc = PanopticAccumulator(1)
    acc.add(_strip((20, 32), (33, 40)), [0, 0], gt, [0], void)  # 2 VOID cells leave the union; the 2nd is all VOID
    assert (acc.tp[0], acc.fp[0], acc.fn[0]) == (1, 0, 0) and acc.compute()['PQ'] == pytest.approx(1.0)
    acc2 = PanopticAccumulator(1)
    acc2.add(_strip((20, 28), (29, 40)), [0, 0], gt, [0], void)  # 10 of 11 cells VOID: not an FP
    assert acc2.tp[0] == 1 and acc2.iou_sum[0] == pytest.approx(8 / 10) and acc2.fp[0] == 0
    acc3 = PanopticAccumulator(1)
    acc3.add(_strip((20, 26), (26, 34)), [0, 0], gt, [0], void)  # 4 of 8 VOID (not over half): an FP
    assert acc3.fp[0] == 1


def _random_world(rng, n_img=6, size=16):
    samples = []
    for _ in range(n_img):
        g = int(rng.integers(0, 5))
        gt_masks, gt_labels = np.zeros((g, size, size), bool), rng.integers(0, len(CLASSES), g)
        for k in range(g):
            x0, y0 = rng.integers(0, size - 4, 2)
            w, h = rng.integers(2, 8, 2)
            gt_masks[k, y0:y0 + h, x0:x0 + w] = True
        preds, labels = [], []
        for k in range(g):  # jittered copies of GT (sometimes with the wrong class)
            if rng.random() < 0.8:
                m = np.roll(gt_masks[k], tuple(rng.integers(-1, 2, 2)), axis=(0, 1))
                m |= rng.random(m.shape) < 0.03
                preds.append(m)
                labels.append(gt_labels[k] if rng.random() < 0.85 else rng.integers(0, len(CLASSES)))
        for _ in range(int(rng.integers(0, 4))):  # random false positives
            m = np.zeros((size, size), bool)
            x0, y0 = rng.integers(0, size - 3, 2)
            m[y0:y0 + int(rng.integers(1, 6)), x0:x0 + int(rng.integers(1, 6))] = True
            preds.append(m)
            labels.append(rng.integers(0, len(CLASSES)))
        masks = np.array(preds, bool).reshape(-1, size, size)
        samples.append((masks, np.array(labels, np.int64), rng.random(len(masks)), gt_masks, gt_labels))
    return samples


def _coco_ap(samples, size):
    coco_mod = pytest.importorskip('pycocotools.coco')
    from pycocotools import mask as mask_utils
    from pycocotools.cocoeval import COCOeval

    def rle(m):
        r = mask_utils.encode(np.asfortranarray(m.astype(np.uint8)))
        r['counts'] = r['counts'].decode()
        return r
    images, anns, dets = [], [], []
    for i, (masks, labels, scores, gt_masks, gt_labels) in enumerate(samples):
        images.append({'id': i, 'height': size, 'width': size})
        for m, c in zip(gt_masks, gt_labels):
            r = rle(m)
            anns.append({'id': len(anns) + 1, 'image_id': i, 'category_id': int(c) + 1, 'segmentation': r,
                         'area': float(mask_utils.area(r)), 'bbox': list(mask_utils.toBbox(r)), 'iscrowd': 0})
        dets += [{'image_id': i, 'category_id': int(c) + 1, 'segmentation': rle(m), 'score': float(s)}
                 for m, c, s in zip(masks, labels, scores)]
    gt = coco_mod.COCO()
    gt.dataset = {'images': images, 'annotations': anns, 'categories': [{'id': c + 1} for c in range(len(CLASSES))]}
    gt.createIndex()
    ev = COCOeval(gt, gt.loadRes(dets), iouType='segm')
    ev.evaluate()
    ev.accumulate()
    prec = ev.eval['precision']  # (T, R, K, A, M); A = 0 all areas, M = 2 the 100 detections
    out = {}
    for t, ti in ((0.5, 0), (0.75, 5)):
        p = prec[ti, :, :, 0, 2]
        out[t] = float(p[p > -1].mean())
    return out


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_mask_ap_equals_cocoeval(seed, capsys):
    rng = np.random.default_rng(seed)
    samples = _random_world(rng)
    metric = BEVMaskMetric(classes=CLASSES)
    for s in samples:
        metric.add(*s)
    got = metric.compute()
    want = _coco_ap(samples, 16)
    capsys.readouterr()
    assert got['indoorbev/AP50'] == pytest.approx(want[0.5], abs=1e-6)
    assert got['indoorbev/AP75'] == pytest.approx(want[0.75], abs=1e-6)
    assert 0 < got['indoorbev/AP75'] < 1


def test_perfect_predictions_and_miou_by_hand():
    gt = _strip((0, 10), (20, 30))
    boxes = np.array([[1.0, 2.0, 0.5, 1.0, 2.0, 1.0, 0.3], [4.0, 0.0, 0.5, 1.0, 1.0, 1.0, -3.0]])
    metric = BEVMaskMetric(classes=('a', 'b'))
    metric.add(gt, [0, 1], [0.9, 0.8], gt, [0, 1], boxes=boxes, gt_boxes=boxes)
    r = metric.compute()
    assert [r[f'indoorbev/{k}'] for k in ('AP50', 'PQ', 'mIoU')] == pytest.approx([1.0, 1.0, 1.0])
    assert r['indoorbev/centre_err'] == r['indoorbev/yaw_err'] == pytest.approx(0.0)
    metric.reset()
    metric.add(_strip((0, 5), (5, 15)), [0, 1], [0.9, 0.8], gt, [0, 1])  # a: 5 / 10; b: 0 / 25
    r = metric.compute()
    assert r['indoorbev/IoU/a'] == pytest.approx(0.5) and r['indoorbev/IoU/b'] == pytest.approx(0.0)
    assert r['indoorbev/mIoU'] == pytest.approx(0.25)


def test_unknown_labels_list_the_classes():
    with pytest.raises(ValueError, match="'a', 'b', 'c'"):
        BEVMaskMetric(classes=CLASSES).add(_strip((0, 3)), [5], [0.5], _strip((0, 3)), [0])


def test_irregular_classes_score_masks_against_their_box_footprints():
    pr, voxel = (-1.6, -1.6, -1.0, 1.6, 1.6, 1.0), (0.1, 0.1)
    ell = [np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 0.0], [-1.0, 0.0]]),
           np.array([[-1.0, 0.0], [0.0, 0.0], [0.0, 1.0], [-1.0, 1.0]])]  # an L of 3 m^2 in a 2 x 2 m box
    gt = rasterize_rings(ell, [0, 0], 1, pr, voxel)
    box = np.array([[0.0, 0.0, 0.0, 2.0, 2.0, 1.0, 0.0]])
    metric = BEVMaskMetric(classes=('chair', 'wall'), irregular=('chair',), point_cloud_range=pr, voxel_size=voxel)
    metric.add(gt, [0], [0.9], gt, [0], boxes=box, gt_boxes=box)
    r = metric.compute()
    assert r['indoorbev/mIoU_irregular_mask'] == pytest.approx(1.0)
    assert r['indoorbev/mIoU_irregular_boxfootprint'] == pytest.approx(0.75)
    table = metric.format_table(r).splitlines()
    assert table[0].split()[2:] == ['AP50', 'AP75', 'IoU', 'PQ', 'SQ', 'RQ']
    assert table[1].split() == ['chair'] + ['100.00'] * 6 and table[2].split() == ['wall'] + ['-'] * 6
    with pytest.raises(ValueError, match=r"irregular=\['sofa'\]"):
        BEVMaskMetric(classes=('chair',), irregular=('sofa',))


def test_box_footprints_follow_the_gt_raster_rule():
    pr, voxel = (-1.6, -1.6, -1.0, 1.6, 1.6, 1.0), (0.1, 0.1)
    leaf = np.array([[0.02, 0.3, 0.0, 0.06, 1.2, 1.0, 0.4]])  # 6 cm thick, under one 10 cm cell
    gt = rasterize_rings(box_rings(leaf), [0], 1, pr, voxel, supersample=2)
    scores = {}
    for s in (1, 2):
        metric = BEVMaskMetric(classes=('chair',), irregular=('chair',), point_cloud_range=pr, voxel_size=voxel,
                               supersample=s)
        metric.add(gt, [0], [0.9], gt, [0], boxes=leaf, gt_boxes=leaf)
        scores[s] = metric.compute()['indoorbev/mIoU_irregular_boxfootprint']
    assert scores[2] == pytest.approx(1.0) and scores[1] < 0.8
    with pytest.raises(ValueError, match='supersample=1.5'):
        BEVMaskMetric(classes=('chair',), supersample=1.5)


def test_mask_ap_ranks_the_instance_set_and_pq_the_kept_segments():
    """An object whose query fell under the foreground threshold: no segment (PQ counts an FN), but the
    instance set (every query, Mask2Former's instance inference) still ranks it for mask AP."""
    gt = np.zeros((1, 8, 8), bool)
    gt[0, 2:6, 2:6] = True
    metric = BEVMaskMetric(classes=('a', 'b'))
    none = (np.zeros((0, 8, 8), bool), np.zeros(0, np.int64), np.zeros(0))
    metric.add(*none, gt, np.array([0]), instances=(gt.copy(), np.array([0]), np.array([0.3])))
    res = metric.compute()
    assert res['indoorbev/AP50'] == pytest.approx(1.0) and res['indoorbev/PQ'] == 0.0
    metric.reset()
    metric.add(*none, gt, np.array([0]))  # without an instance set AP ranks the (empty) segments
    assert metric.compute()['indoorbev/AP50'] == 0.0
