"""HistoryVelocity: velocities from past detections under ego motion; the detector's hook for the
heads with a ``tracker_context``."""
import numpy as np
import pytest
import torch
import torch.nn as nn

import bevstack.models.temporal  # noqa: F401
import test_temporal_model as tm  # the temporal area's tiny model and streamed frames
from bevstack import geometry
from bevstack.constants import DETECTION_CLASSES
from bevstack.models.temporal import HistoryVelocity
from bevstack.registry import TRACKERS

CAR, TRUCK, PED = (DETECTION_CLASSES.index(c) for c in ('car', 'truck', 'pedestrian'))
HEAD_VEL = 9.9  # the "head's" velocity: must be replaced where the history supports it
MOVER_V = np.array([6.0, -3.0])  # m/s over the ground (global frame)
# (label, global xy at t = 0, global velocity)
OBJECTS = [(CAR, (20.0, 5.0), (0.0, 0.0)), (CAR, (10.0, -10.0), tuple(MOVER_V)),
           (TRUCK, (-15.0, 20.0), (0.0, 0.0)), (PED, (5.0, 8.0), (1.0, 0.0))]


def _pose(t):
    """The ego drives forward and turns: 0.5 s per frame."""
    return geometry.make_transform([4.0 * t, 1.0 * t, 0.0], geometry.yaw_to_quat(0.15 * t))


def _frame(t, aug=np.eye(4), scene='scA', t0=0):
    """(det result, meta) of frame t: every object seen exactly where it is, in the augmented ego frame."""
    to_ego = aug @ np.linalg.inv(_pose(t))
    xy = []
    for _, p0, v in OBJECTS:
        g = np.array([*(np.array(p0) + 0.5 * t * np.array(v)), 0.0, 1.0])
        xy.append((to_ego @ g)[:2])
    boxes = torch.zeros(len(OBJECTS), 9)
    boxes[:, :2] = torch.tensor(np.array(xy), dtype=torch.float32)
    boxes[:, 3:6] = torch.tensor([4.5, 1.9, 1.6])
    boxes[:, 7:9] = HEAD_VEL
    res = dict(boxes=boxes, scores=torch.full((len(OBJECTS),), 0.8),
               labels=torch.tensor([o[0] for o in OBJECTS]))
    meta = dict(sample_token=f'{scene}-{t}', scene_token=scene, timestamp=t0 + 10 ** 9 + 500_000 * t,
                ego2global=_pose(t).tolist(), bev_aug=aug.tolist())
    return res, meta


def _stream(hv, frames):
    return [hv([res], [meta])[0]['boxes'] for res, meta in frames]


@pytest.mark.parametrize('aug_yaw, flip', [(0.0, False), (0.3, True)])
def test_static_objects_stand_still_and_a_mover_is_recovered_under_ego_motion(aug_yaw, flip):
    aug = geometry.make_transform([0.0, 0.0, 0.0], geometry.yaw_to_quat(aug_yaw))
    if flip:
        aug = np.diag([1.0, -1.0, 1.0, 1.0]) @ aug
    hv = TRACKERS.build(dict(type='HistoryVelocity')).eval()
    out = _stream(hv, [_frame(t, aug) for t in range(5)])
    assert torch.all(out[0][:, 7:9] == HEAD_VEL)  # no past: the head's velocity stays
    assert torch.all(out[1][:3, 7:9] == HEAD_VEL)  # one past frame < min_support
    last = out[4][:, 7:9]
    assert torch.allclose(last[0], torch.zeros(2)) and torch.allclose(last[2], torch.zeros(2))
    # the mover's velocity over the ground, in the current (augmented) ego frame's axes
    to_cur = (aug @ np.linalg.inv(_pose(4)))[:2, :2]
    assert torch.allclose(last[1].double(), torch.tensor(to_cur @ MOVER_V), atol=1e-3)
    assert torch.all(last[3] == HEAD_VEL)  # pedestrians are not in the default classes


def test_a_new_scene_or_time_going_back_clears_the_history():
    hv = TRACKERS.build(dict(type='HistoryVelocity'))
    _stream(hv, [_frame(t) for t in range(4)])
    assert len(hv._frames) == 4
    new_scene = _stream(hv, [_frame(0, scene='scB', t0=10 ** 8)])[0]
    assert torch.all(new_scene[:, 7:9] == HEAD_VEL) and len(hv._frames) == 1
    back = _stream(hv, [_frame(0, scene='scB', t0=0)])[0]  # same scene, earlier timestamp
    assert torch.all(back[:, 7:9] == HEAD_VEL) and len(hv._frames) == 1
    hv.train()
    assert hv._frames == []


def test_only_the_configured_classes_and_confident_boxes_are_touched():
    hv = TRACKERS.build(dict(type='HistoryVelocity', classes=('truck',), min_score=0.9))
    out = _stream(hv, [_frame(t) for t in range(5)])[-1]
    assert torch.all(out[:, 7:9] == HEAD_VEL)  # every box scores 0.8 < 0.9
    hv = TRACKERS.build(dict(type='HistoryVelocity', classes=('truck',)))
    out = _stream(hv, [_frame(t) for t in range(5)])[-1]
    assert torch.allclose(out[2, 7:9], torch.zeros(2))
    assert torch.all(out[[0, 1, 3], 7:9] == HEAD_VEL)
    # the mover (6.7 m/s) is faster than a 5 m/s car: no hypothesis explains it, the head's stays
    hv = TRACKERS.build(dict(type='HistoryVelocity', class_max_speed={'car': 5.0}))
    out = _stream(hv, [_frame(t) for t in range(5)])[-1]
    assert torch.all(out[1, 7:9] == HEAD_VEL) and torch.allclose(out[0, 7:9], torch.zeros(2))


def test_bad_metas_and_options_fail_clearly():
    hv = TRACKERS.build(dict(type='HistoryVelocity'))
    res, meta = _frame(0)
    with pytest.raises(KeyError, match="scA-0 has no .ego2global"):
        hv([res], [{k: v for k, v in meta.items() if k != 'ego2global'}])
    with pytest.raises(KeyError, match='scene_token'):
        hv([res], [{k: v for k, v in meta.items() if k != 'scene_token'}])
    with pytest.raises(ValueError, match="unknown classes \\['lorry'\\]"):
        HistoryVelocity(classes=('car', 'lorry'))
    with pytest.raises(ValueError, match="class_max_speed classes \\['van'\\]"):
        HistoryVelocity(class_max_speed={'van': 3.0})
    with pytest.raises(ValueError, match='support_radius'):
        HistoryVelocity(support_radius=0.0)


class _FixedVelocity(nn.Module):
    """Stand-in tracker: every box gets velocity (7, -7)."""

    def forward(self, parts, metas):
        for p in parts:
            p['boxes'] = p['boxes'].clone()
            p['boxes'][:, 7:9] = torch.tensor([7.0, -7.0])
        return parts


def test_the_detector_hook_rewrites_the_kept_cells_of_det_boxes_when_streaming():
    model = tm.build()
    model.history_velocity = _FixedVelocity()
    boxes_all = torch.randn(1, 10, 9)
    before = boxes_all.clone()
    parts = [dict(boxes=boxes_all[0, [2, 5]].clone(), labels=torch.tensor([CAR, CAR]),
                  scores=torch.ones(2))]
    batch = tm._frame(0)
    context = {'det.boxes': boxes_all, 'det.keep': [torch.tensor([2, 5])]}
    out = model.refine_predictions('det', parts, batch, context)
    assert torch.all(out[0]['boxes'][:, 7:9] == torch.tensor([7.0, -7.0]))
    new = context['det.boxes']
    assert torch.all(new[0, [2, 5], 7:9] == torch.tensor([7.0, -7.0]))
    keep_rest = torch.ones(10, dtype=torch.bool)
    keep_rest[[2, 5]] = False
    assert torch.equal(new[0, keep_rest], boxes_all[0, keep_rest]) and torch.equal(new[..., :7], boxes_all[..., :7])
    assert torch.equal(boxes_all, before)  # a new tensor, not written in place
    # a clip batch (history recomputed, no past detections) and the other heads pass through
    clip_parts = [dict(boxes=boxes_all[0, [2]].clone())]
    assert model.refine_predictions('det', clip_parts, dict(batch, hist_img=None), {})[0]['boxes'] is \
        clip_parts[0]['boxes']
    assert model.refine_predictions('motion', clip_parts, batch, {}) is clip_parts


def test_any_head_with_a_tracker_context_feeds_the_tracker_under_any_name():
    """What a head gives the tracker is the head's own ``tracker_context``, not its name in the config."""
    model = tm.build()
    model.history_velocity = _FixedVelocity()
    assert model.heads['det'].tracker_context == 'det' and getattr(model.heads['map'], 'tracker_context', None) is None

    class _UserHead(nn.Module):
        tracker_context = 'mine'

    model.heads['boxes'] = _UserHead()
    context = {'mine.boxes': torch.zeros(1, 4, 9), 'mine.keep': [torch.tensor([1])]}
    parts = [dict(boxes=torch.zeros(1, 9), labels=torch.tensor([CAR]), scores=torch.ones(1))]
    model.refine_predictions('boxes', parts, tm._frame(0), context)
    assert context['mine.boxes'][0, 1, 7:9].tolist() == [7.0, -7.0] and not context['mine.boxes'][0, 0].any()
    assert model.refine_predictions('map', parts, tm._frame(0), {}) is parts


def test_streaming_predict_with_the_history_velocity_runs_and_the_config_enables_it():
    cfg = tm._shrink_temporal(tm.hd.model_section(tm.TINY_T)['model'])
    assert cfg['history_velocity']['type'] == 'HistoryVelocity'
    model = tm.build()
    assert type(model.history_velocity).__name__ == 'HistoryVelocity' and model.history_velocity.alternatives == 1
    assert 'HistoryVelocity' in TRACKERS.list()  # a tracker, not a root model
    model.history_velocity = TRACKERS.build(dict(type='HistoryVelocity', min_score=0.0))
    with torch.no_grad():
        outs = [model.predict(tm._frame(t))[0] for t in range(3)]
    assert all(o['boxes'].shape[-1] == 9 and torch.isfinite(o['boxes']).all() for o in outs)
    assert len(model.history_velocity._frames) == 3
    leaked = ('track_past', 'track_past_mask', 'velocity_alternatives', 'velocity_alternatives_mask')
    assert not any(k in o for o in outs for k in leaked)  # context only, not outputs


def test_track_past_holds_the_supporting_past_centres_in_the_current_frame():
    aug = geometry.make_transform([0.0, 0.0, 0.0], geometry.yaw_to_quat(0.3))
    hv = TRACKERS.build(dict(type='HistoryVelocity')).eval()
    outs = [hv(*map(lambda x: [x], _frame(t, aug))) for t in range(5)]
    assert not outs[1][0]['track_past_mask'].any()  # one past frame < min_support
    past, ok = outs[4][0]['track_past'], outs[4][0]['track_past_mask']  # (4 objects, 4 slots, 2)
    assert past.shape == (4, 4, 2) and ok[:3].all() and not ok[3].any()  # the pedestrian is not tracked
    to_cur = aug @ np.linalg.inv(_pose(4))
    for slot, t in enumerate(range(4)):  # oldest first: slot 0 is frame 0 (2 s ago)
        g = np.array([*(np.array(OBJECTS[1][1]) + 0.5 * t * MOVER_V), 0.0, 1.0])
        assert torch.allclose(past[1, slot].double(), torch.tensor((to_cur @ g)[:2]), atol=1e-3)
    # a missed frame leaves its slot empty
    hv = TRACKERS.build(dict(type='HistoryVelocity')).eval()
    for t in range(5):
        res, meta = _frame(t)
        if t == 2:
            res = dict(boxes=res['boxes'][:0], scores=res['scores'][:0], labels=res['labels'][:0])
        out = hv([res], [meta])[0]
    assert out['track_past_mask'][1].tolist() == [True, True, False, True]


def test_standing_still_counts_past_boxes_of_any_tracked_class():
    """A parked truck seen as a bus in the past frames, and a truck driving through its spot: the bus
    boxes support standing still, so the decoy's line (which the truck's own class alone would pick) loses."""
    bus = DETECTION_CLASSES.index('bus')
    v = np.array([8.0, 0.0])

    def frame(t):  # t = 0..4, 0.5 s apart; the current frame is t = 4
        xy, lab = [(0.0, 0.0)], [TRUCK if t == 4 else bus]
        if t < 4:
            xy.append(tuple(-v * 0.5 * (4 - t)))  # the decoy truck on a line ending at the spot now
            lab.append(TRUCK)
        boxes = torch.zeros(len(xy), 9)
        boxes[:, :2] = torch.tensor(xy)
        boxes[:, 7:9] = HEAD_VEL
        meta = dict(sample_token=f's-{t}', scene_token='s', timestamp=10 ** 9 + 500_000 * t,
                    ego2global=np.eye(4).tolist())
        return dict(boxes=boxes, scores=torch.full((len(xy),), 0.8), labels=torch.tensor(lab)), meta

    hv = HistoryVelocity()
    out = [hv(*map(lambda x: [x], frame(t)))[0]['boxes'] for t in range(5)][-1]
    assert torch.allclose(out[0, 7:9], torch.zeros(2), atol=1e-4), out[0, 7:9]
