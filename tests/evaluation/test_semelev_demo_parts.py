"""The semelev demo's verdict and the visualize panels (issue 24 sec. 6b, tools/visualize.py)."""
import cv2
import numpy as np

from bevstack.demos.semelev import verdict
from bevstack.postprocess.semelev_panels import CLUSTER_RGB, cluster_legend, cluster_rgb, draw_semelev

GOOD = {'semelev/mIoU_in': 0.35, 'semelev/MAE_in': 0.1, 'semelev/MAE_median_baseline_in': 0.5,
        'semelev/mIoU_out': 0.2, 'semelev/MAE_out': 0.3, 'semelev/MAE_median_baseline_out': 0.4}


def test_verdict_judges_the_in_train_row_and_reports_the_other():
    lines, ok = verdict(GOOD, minutes=10.0)
    assert ok and sum('ok' in ln for ln in lines) == 3 and any('0.7500' in ln and 'reported' in ln for ln in lines)
    assert not any('issue 24' in ln for ln in lines)
    lines, ok = verdict(dict(GOOD, **{'semelev/MAE_in': 0.31}), 10.0)  # 0.62x the median map
    assert not ok and any('semelev_elevation.md' in ln for ln in lines)  # the missed floor points at its study
    assert not verdict(dict(GOOD, **{'semelev/mIoU_in': 0.29}), 10.0)[1]
    assert not verdict(GOOD, minutes=21.0)[1]
    lines, ok = verdict({}, 1.0)  # nothing scored: every floor missed, none crashes
    assert not ok and sum('NOT MET' in ln for ln in lines) == 2


def test_panels_colour_the_clusters_and_write_a_png(tmp_path):
    sem = np.array([[0, 4], [255, 7]])
    rgb = cluster_rgb(sem)
    np.testing.assert_allclose(rgb[0, 0], CLUSTER_RGB[0])
    np.testing.assert_allclose(rgb[0, 1], CLUSTER_RGB[4])
    assert (rgb[1] == 0).all()  # ignore and unknown ids are black
    gt_elev = np.where(np.eye(20, dtype=bool), np.nan, 0.5).astype(np.float32)
    path = tmp_path / 'x_semelev.png'
    draw_semelev(np.zeros((20, 20), np.int64), gt_elev, np.ones((20, 20), np.int64), np.zeros((20, 20)), str(path),
                 title='urban-00 (in train)')
    img = cv2.imread(str(path))
    assert img is not None and img.shape[1] > 2 * img.shape[0]  # four panels side by side


def test_the_panels_legend_names_each_cluster_colour():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig = plt.figure()
    names = ('flat', 'rough', 'vegetation', 'static', 'dynamic')
    cluster_legend(fig, names)
    legend = fig.legends[0]
    assert [t.get_text() for t in legend.get_texts()] == list(names) + ['ignore']
    np.testing.assert_allclose(legend.legend_handles[3].get_facecolor()[:3], CLUSTER_RGB[3])
    fig2 = plt.figure()
    cluster_legend(fig2, None)  # a dataset without a class map: numbered
    assert fig2.legends[0].get_texts()[0].get_text() == 'cluster 0'
    plt.close('all')


def test_the_drivable_demo_judges_through_the_same_report_helpers():
    from bevstack.demos.drivable import verdict as drivable_verdict
    good = {'drivable/IoU_road': 0.8, 'drivable/IoU_road_nondrivable': 0.5, 'drivable/IoU_road_nondrivable_rejection': 0.6,
            'drivable/IoU_road_flat': 0.9, 'drivable/IoU_road_flat_rejection': 0.9}
    lines, ok = drivable_verdict(good, 10.0)
    assert ok and len(lines) == 4 and all(ln.endswith('ok') for ln in lines)
    assert not drivable_verdict(dict(good, **{'drivable/IoU_road': 0.6}), 10.0)[1]
