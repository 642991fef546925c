"""Helpers shared by the evaluation tests: random scenes as devkit EvalBoxes and as DetBoxes."""
import numpy as np
from nuscenes.eval.common.data_classes import EvalBoxes
from nuscenes.eval.detection.algo import accumulate, calc_ap, calc_tp
from nuscenes.eval.common.utils import center_distance
from nuscenes.eval.detection.config import config_factory
from nuscenes.eval.detection.constants import TP_METRICS
from nuscenes.eval.detection.data_classes import DetectionBox, DetectionMetrics

from bevstack.constants import ATTRIBUTES, DETECTION_CLASSES, DEFAULT_ATTRIBUTE
from bevstack.evaluation.detection.boxes import ATTR_INDEX, CLASS_INDEX, DetBoxes
from bevstack.geometry import yaw_to_quat


def random_scene(seed, n_samples=6, n_gt=25, dup=0.3, fp=0.4, classes=DETECTION_CLASSES,
                 tie_scores=False, nan_vel=0.1):
    """-> (gt list, pred list) of dicts in the submission layout, plus sample tokens."""
    rng = np.random.default_rng(seed)
    tokens = [f'sample{seed}_{i}' for i in range(n_samples)]
    gts, preds = [], []
    for tok in tokens:
        for _ in range(rng.integers(0, n_gt + 1)):
            c = classes[rng.integers(len(classes))]
            attr = DEFAULT_ATTRIBUTE[c] if rng.random() > 0.2 else ''
            if attr and rng.random() < 0.3:
                attr = ATTRIBUTES[rng.integers(len(ATTRIBUTES))]
            vel = rng.normal(0, 3, 2)
            if rng.random() < nan_vel:
                vel = np.array([np.nan, np.nan])
            g = dict(sample_token=tok, translation=rng.uniform(-30, 30, 3).round(1),
                     size=rng.uniform(0.3, 5, 3), yaw=rng.uniform(-np.pi, np.pi),
                     velocity=vel, detection_name=c, attribute_name=attr)
            gts.append(g)
            n_det = 1 + (rng.random() < dup) * rng.integers(1, 3)
            for _ in range(n_det if rng.random() < 0.8 else 0):
                p = dict(g)
                p['translation'] = g['translation'] + np.r_[rng.normal(0, 0.8, 2), rng.normal(0, .2)]
                p['size'] = g['size'] * rng.uniform(0.7, 1.3, 3)
                p['yaw'] = g['yaw'] + rng.normal(0, 0.5)
                p['velocity'] = rng.normal(0, 3, 2) if rng.random() < .5 else np.nan_to_num(vel)
                p['attribute_name'] = attr if rng.random() < .7 else DEFAULT_ATTRIBUTE[c]
                p['detection_score'] = float(rng.random())
                preds.append(p)
        for _ in range(int(fp * n_gt)):
            c = classes[rng.integers(len(classes))]
            preds.append(dict(sample_token=tok, translation=rng.uniform(-30, 30, 3),
                              size=rng.uniform(0.3, 5, 3), yaw=rng.uniform(-3, 3),
                              velocity=rng.normal(0, 2, 2), detection_name=c,
                              attribute_name=DEFAULT_ATTRIBUTE[c], detection_score=float(rng.random())))
    if tie_scores:
        for p in preds:
            p['detection_score'] = float(np.round(p['detection_score'], 1))
    preds.sort(key=lambda p: tokens.index(p['sample_token']))  # samples stay contiguous
    return gts, preds, tokens


def to_evalboxes(boxes, tokens, is_gt):
    eb = EvalBoxes()
    per = {t: [] for t in tokens}
    for b in boxes:
        per[b['sample_token']].append(DetectionBox(
            sample_token=b['sample_token'], translation=tuple(float(v) for v in b['translation']),
            size=tuple(float(v) for v in b['size']),
            rotation=tuple(float(v) for v in yaw_to_quat(b['yaw'])),
            velocity=tuple(float(v) for v in b['velocity']), num_pts=5 if is_gt else -1,
            detection_name=b['detection_name'],
            detection_score=-1.0 if is_gt else b['detection_score'],
            attribute_name=b['attribute_name']))
    for t in tokens:
        eb.add_boxes(t, per[t])
    return eb


def to_detboxes(boxes, tokens, is_gt):
    idx = {t: i for i, t in enumerate(tokens)}
    if not boxes:
        return DetBoxes.empty(with_scores=not is_gt)
    return DetBoxes.from_quaternions(
        [idx[b['sample_token']] for b in boxes], [CLASS_INDEX[b['detection_name']] for b in boxes],
        [b['translation'] for b in boxes], [b['size'] for b in boxes],
        [yaw_to_quat(b['yaw']) for b in boxes], [b['velocity'] for b in boxes],
        [ATTR_INDEX[b['attribute_name']] for b in boxes],
        None if is_gt else [b['detection_score'] for b in boxes],
        [5] * len(boxes) if is_gt else None)


def devkit_metrics(gt_eb, pred_eb):
    """The body of DetectionEval.evaluate() run on EvalBoxes (no NuScenes object needed)."""
    cfg = config_factory('detection_cvpr_2019')
    metrics = DetectionMetrics(cfg)
    mds = {}
    for c in cfg.class_names:
        for th in cfg.dist_ths:
            mds[(c, th)] = accumulate(gt_eb, pred_eb, c, center_distance, th)
            metrics.add_label_ap(c, th, calc_ap(mds[(c, th)], cfg.min_recall, cfg.min_precision))
        for m in TP_METRICS:
            if (c == 'traffic_cone' and m in ('attr_err', 'vel_err', 'orient_err')) or \
                    (c == 'barrier' and m in ('attr_err', 'vel_err')):
                tp = np.nan
            else:
                tp = calc_tp(mds[(c, cfg.dist_th_tp)], cfg.min_recall, m)
            metrics.add_label_tp(c, m, tp)
    return metrics, mds


def assert_summaries_equal(ours: dict, theirs: dict, tol=1e-6):
    """Compare two metrics_summary dicts on every number (NaN == NaN)."""
    def close(a, b, where):
        assert (np.isnan(a) and np.isnan(b)) or abs(a - b) <= tol, f'{where}: ours {a} devkit {b}'
    close(ours['mean_ap'], theirs['mean_ap'], 'mean_ap')
    close(ours['nd_score'], theirs['nd_score'], 'nd_score')
    for m in TP_METRICS:
        close(ours['tp_errors'][m], theirs['tp_errors'][m], f'tp_errors.{m}')
        close(ours['tp_scores'][m], theirs['tp_scores'][m], f'tp_scores.{m}')
    for c in DETECTION_CLASSES:
        close(ours['mean_dist_aps'][c], theirs['mean_dist_aps'][c], f'AP.{c}')
        for th, v in theirs['label_aps'][c].items():
            close(ours['label_aps'][c][float(th)], v, f'AP@{th}.{c}')
        for m in TP_METRICS:
            close(ours['label_tp_errors'][c][m], theirs['label_tp_errors'][c][m], f'{m}.{c}')
