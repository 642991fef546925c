"""Connected pieces of the IndoorBEV masks (bevstack/models/heads/mask_pieces.py): against a flood fill, specks,
the instance set of mask AP, the piece size in cells, and the head's predict on them."""
from collections import deque

import numpy as np
import pytest
import torch

from bevstack.registry import BuildError
from bevstack.models.heads.mask_pieces import min_piece_cells, piece_instances, split_panoptic
from bevstack.models.heads.mask_query_decoder import centre_on_footprint, split_decoded

from test_heads_mask_query import RANGE, _batch, _detector  # the tests' 32 x 32 model


def _flood_pieces(pan: np.ndarray, n: int, min_cells: int):
    """Reference: per segment in order, its 8-connected pieces by breadth-first flood fill, as sets of cells."""
    h, w = pan.shape
    seen = np.zeros_like(pan, bool)
    out = []
    for k in range(n):
        for start in zip(*np.nonzero(pan == k)):
            if seen[start]:
                continue
            cells, todo = set(), deque([start])
            seen[start] = True
            while todo:
                i, j = todo.popleft()
                cells.add((i, j))
                for di in (-1, 0, 1):
                    for dj in (-1, 0, 1):
                        a, b = i + di, j + dj
                        if 0 <= a < h and 0 <= b < w and not seen[a, b] and pan[a, b] == k:
                            seen[a, b] = True
                            todo.append((a, b))
            if len(cells) >= min_cells:
                out.append((k, cells))
    return out


def test_split_panoptic_equals_a_flood_fill_on_random_maps():
    rng = np.random.default_rng(0)
    for trial in range(20):
        n = int(rng.integers(1, 5))
        pan = rng.integers(-1, n, size=(24, 20))
        pan[rng.random(pan.shape) < 0.4] = -1  # sparse maps fall into many pieces
        min_cells = int(rng.integers(1, 4))
        got, source = split_panoptic(torch.from_numpy(pan), n, min_cells)
        ref = _flood_pieces(pan, n, min_cells)
        assert source.tolist() == [k for k, _ in ref]
        pieces = [{tuple(c) for c in np.argwhere(got.numpy() == p)} for p in range(len(ref))]
        # the same pieces, numbered segment by segment (within a segment in any order)
        for k in set(source.tolist()):
            assert sorted(map(sorted, (pieces[p] for p in range(len(ref)) if source[p] == k))) == \
                sorted(map(sorted, (c for s, c in ref if s == k)))
        assert ((got.numpy() >= 0).sum()) == sum(len(c) for _, c in ref)  # specks and empty cells are -1


def test_two_blobs_of_one_segment_are_two_pieces_corners_join_and_specks_go():
    pan = torch.full((16, 16), -1, dtype=torch.long)
    pan[1:4, 1:4] = 0  # segment 0: two separate 3 x 3 blobs and a 2-cell speck
    pan[10:13, 10:13] = 0
    pan[14, 1:3] = 0
    pan[6:8, 6:8] = 1  # segment 1: two squares touching at a corner (8-connected: one piece)
    pan[8:10, 8:10] = 1
    got, source = split_panoptic(pan, 2, min_cells=4)
    assert source.tolist() == [0, 0, 1]
    assert (got[1:4, 1:4] == 0).all() and (got[10:13, 10:13] == 1).all()
    assert (got[6:10, 6:10][pan[6:10, 6:10] == 1] == 2).all()
    assert (got[14, 1:3] == -1).all()


def test_piece_instances_score_each_piece_by_its_own_mask_probability():
    probs = torch.zeros(3, 12, 12)
    probs[0, 0:3, 0:3] = 0.9  # query 0: two pieces of different confidence
    probs[0, 8:11, 8:11] = 0.6
    probs[1, 5:7, 5:7] = 0.95  # query 1: scored 0, no instance
    probs[2, 0, 11] = 0.99  # query 2: a 1-cell speck under min_cells
    scores, labels = torch.tensor([0.5, 0.0, 0.8]), torch.tensor([2, 1, 0])
    inst = piece_instances(scores, labels, probs, min_cells=2)
    assert inst['inst_masks'].shape == (2, 12, 12) and inst['inst_labels'].tolist() == [2, 2]
    assert inst['inst_scores'].tolist() == pytest.approx([0.45, 0.30])
    assert inst['inst_masks'][0, 0:3, 0:3].all() and inst['inst_masks'][0].sum() == 9
    # a mask fallen into 144 specks keeps only its best max_pieces (what mask AP ranks at most)
    grid = torch.zeros(1, 24, 24)
    grid[0, ::2, ::2] = torch.linspace(0.51, 0.99, 144).view(12, 12)
    few = piece_instances(torch.tensor([1.0]), torch.tensor([0]), grid, min_cells=1, max_pieces=5)
    assert few['inst_scores'].tolist() == pytest.approx(torch.linspace(0.51, 0.99, 144)[-5:].flip(0).tolist())
    assert few['inst_masks'].shape == (5, 24, 24) and (few['inst_masks'].flatten(1).sum(1) == 1).all()
    empty = piece_instances(torch.zeros(3), labels, probs, min_cells=2)
    assert empty['inst_masks'].shape == (0, 12, 12) and len(empty['inst_scores']) == 0


def test_min_piece_cells_from_an_area_and_the_grid():
    assert min_piece_cells(0.05, (-3.2, -3.2, 0, 3.2, 3.2, 2), (128, 128)) == 20  # 5 cm cells
    assert min_piece_cells(0.05, (-5.12, -5.12, 0, 5.12, 5.12, 2), (512, 512)) == 125  # 2 cm cells
    assert min_piece_cells(None, RANGE, (32, 32)) == 0


def test_boxes_move_to_their_pieces_centroid():  # split_decoded centres a piece's box as a whole mask's
    cells = torch.zeros(2, 32, 32, dtype=torch.bool)
    cells[0, 0:2, 0:2] = True
    cells[1, 30:32, 10:12] = True
    boxes = torch.tensor([[9.0, 9.0, 0.3, 1.0, 2.0, 0.5, 0.1]]).repeat(2, 1)
    out = centre_on_footprint(boxes[None], cells[None].float(), RANGE)[0]
    assert out[:, :2].tolist() == [pytest.approx([-1.5, -1.5]), pytest.approx([1.5, -0.5])]
    assert torch.equal(out[:, 2:], boxes[:, 2:])


def test_the_head_predicts_pieces_whose_masks_are_their_panoptic_cells():
    with pytest.raises(BuildError, match="min_piece_area must be an area"):
        _detector(min_piece_area=0.0)
    det = _detector(min_piece_area=0.03, score_threshold=0.2, overlap_threshold=0.2).eval()  # 3 cells of 0.1 m
    assert det.head.piece_cells((32, 32)) == 3
    batch = _batch()
    pred = det.predict(batch)[0]
    out = det.head.decode(det.extract_bev(batch), batch, {})
    whole = split_decoded(out)[0]
    assert len(pred['labels']) > 0
    for k, mask in enumerate(pred['masks']):
        assert torch.equal(mask, pred['panoptic'] == k) and mask.sum() >= 3
    # every piece's cells come from one whole segment of the same class
    for k, mask in enumerate(pred['masks']):
        src = whole['panoptic'][mask].unique()
        assert len(src) == 1 and whole['labels'][src[0]] == pred['labels'][k]
    with pytest.raises(ValueError, match='point_cloud_range'):
        split_decoded(out, 3)


@pytest.mark.parametrize('piece_area', [None, 0.03])
def test_without_the_instance_set_predict_gives_the_same_segments_and_no_instances(piece_area):
    det = _detector(min_piece_area=piece_area, score_threshold=0.2, overlap_threshold=0.2).eval()
    batch = _batch()
    full = det.predict(batch)
    det.head.instance_set = False  # a deployed model: the kept segments only
    lean = det.predict(batch)
    assert len(full) == len(lean) and any(len(p['labels']) for p in full)
    for f, l in zip(full, lean):
        assert 'inst_masks' in f and not any(k.startswith('inst_') for k in l)
        assert {k: v for k, v in f.items() if not k.startswith('inst_')}.keys() == l.keys()
        for k, v in l.items():
            assert v == f[k] if k == 'sample_token' else torch.equal(v, f[k]), k
