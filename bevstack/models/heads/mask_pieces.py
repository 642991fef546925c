"""Connected pieces of BEV masks: a segment (or a query's mask) whose cells fall apart in the plane is read as
that many objects, one per 8-connected piece, and pieces under a minimum area are dropped as specks.

Why (docs/experiments/indoorbev_r14_mask_pieces.md): the tiny model's queries often paint several separate
objects of one class (the chairs round a table) in one mask, so none of them matches at IoU > 0.5, and its masks
leave specks of a few cells that count as false positives. The pieces are taken after the merge, on the per-scan
outputs (`split_decoded`), so eager and onnxruntime share them; the fixed-shape graph is unchanged."""
from __future__ import annotations

import math
from typing import Iterator, List, NamedTuple, Optional, Sequence, Tuple

import numpy as np
import torch
from scipy import ndimage

EIGHT = np.ones((3, 3), bool)  # 8-connectivity: cells touching at a corner are one piece


def min_piece_cells(min_area: Optional[float], point_cloud_range: Sequence[float], grid: Tuple[int, int]) -> int:
    """A piece's minimum area in m^2 -> cells of the (H, W) grid over the range (0: no pieces)."""
    if not min_area:
        return 0
    x0, y0, _, x1, y1, _ = point_cloud_range
    cell = (x1 - x0) / grid[0] * (y1 - y0) / grid[1]
    return max(1, math.ceil(min_area / cell - 1e-9))


def _bounding_slices(masks: np.ndarray) -> List[Optional[Tuple[slice, slice]]]:
    """Per mask (K, H, W) its bounding rows / columns (None when empty)."""
    out = []
    for rows, cols in zip(masks.any(2), masks.any(1)):
        r, c = np.flatnonzero(rows), np.flatnonzero(cols)
        out.append((slice(r[0], r[-1] + 1), slice(c[0], c[-1] + 1)) if len(r) else None)
    return out


class Labelled(NamedTuple):
    """One mask's 8-connected components on its bounding box: ``comp`` (h, w) component ids (0 outside the
    mask), ``ids`` those with >= min_cells cells and their ``sizes``."""
    k: int
    box: Tuple[slice, slice]
    comp: np.ndarray
    ids: np.ndarray
    sizes: np.ndarray


def label_pieces(masks: np.ndarray, min_cells: int) -> Iterator[Labelled]:
    """masks (K, H, W) bool -> per mask with a piece of >= ``min_cells`` cells its labelling. One
    ``ndimage.label`` per mask on its box (a loop over the masks; per piece only array lookups)."""
    for k, box in enumerate(_bounding_slices(masks)):
        if box is None:
            continue
        comp, n = ndimage.label(masks[k][box], EIGHT)
        sizes = np.bincount(comp.ravel(), minlength=n + 1)
        ids = np.flatnonzero(sizes[1:] >= min_cells) + 1
        if len(ids):
            yield Labelled(k, box, comp, ids, sizes[ids])


def split_panoptic(panoptic: torch.Tensor, n_segments: int, min_cells: int) -> Tuple[torch.Tensor, torch.Tensor]:
    """panoptic (H, W) indices into ``n_segments`` segments (-1 none) -> the map of their pieces (pieces of one
    segment in a row, segments in order; specks -1) and per piece the segment it came from (P,)."""
    pan = panoptic.numpy()
    masks = pan[None] == np.arange(n_segments)[:, None, None]
    out = np.full(pan.shape, -1, np.int64)
    source = []
    for lab in label_pieces(masks, min_cells):
        lut = np.full(lab.comp.max() + 1, -1, np.int64)  # component id -> piece index (specks, outside: -1)
        lut[lab.ids] = len(source) + np.arange(len(lab.ids))
        inside = lab.comp > 0  # the segments do not overlap: a box holds only its own segment's components
        out[lab.box][inside] = lut[lab.comp[inside]]
        source += [lab.k] * len(lab.ids)
    return torch.from_numpy(out), torch.tensor(source, dtype=torch.long)


def piece_instances(scores: torch.Tensor, labels: torch.Tensor, mask_probs: torch.Tensor, min_cells: int,
                    max_pieces: int = 100) -> dict:
    """`instance_set` on pieces: every query with a score > 0 gives each piece of its mask (probability > 0.5),
    scored p_class x the mean mask probability over the piece; the ``max_pieces`` best are kept (COCO's 100
    detections a scan, what mask AP ranks; a fragmented mask cannot flood it). -> inst_masks (M, H, W) bool,
    inst_labels, inst_scores (M,)."""
    idx = torch.nonzero(scores > 0).flatten()
    probs = mask_probs[idx].numpy()
    found = list(label_pieces(probs > 0.5, min_cells))
    query, value = [], []
    for lab in found:  # per mask: its pieces' mean probabilities in one weighted bincount
        prob_sum = np.bincount(lab.comp.ravel(), weights=probs[lab.k][lab.box].ravel(), minlength=lab.comp.max() + 1)
        query.append(np.full(len(lab.ids), lab.k))
        value.append(float(scores[idx[lab.k]]) * prob_sum[lab.ids] / lab.sizes)
    value = np.concatenate(value) if value else np.zeros(0)
    best = np.argsort(-value, kind='stable')[:max_pieces]
    which = [(m, i) for m, lab in enumerate(found) for i in range(len(lab.ids))]  # flat piece -> (mask, id)
    cells = np.zeros((len(best),) + probs.shape[1:], bool)
    for row, j in enumerate(best):
        lab = found[which[j][0]]
        cells[row][lab.box] = lab.comp == lab.ids[which[j][1]]
    src = idx[torch.from_numpy(np.concatenate(query)[best] if query else np.zeros(0, np.int64)).long()]
    return dict(inst_masks=torch.from_numpy(cells), inst_labels=labels[src],
                inst_scores=torch.from_numpy(value[best]).to(scores.dtype))


def centre_boxes_on(boxes: torch.Tensor, cells: torch.Tensor, point_cloud_range: Sequence[float]) -> torch.Tensor:
    """boxes (P, 7) with x, y moved to the centroid of their piece's cells (P, H, W) (row i along +x, column j
    along +y, cell centres), as `centre_on_footprint` does for a whole mask."""
    if not len(boxes):
        return boxes
    _, h, w = cells.shape
    x0, y0, _, x1, y1, _ = point_cloud_range
    c = cells.to(boxes.dtype)
    area = c.flatten(1).sum(1).clamp_min(1)
    i = (c.sum(2) * torch.arange(h, dtype=boxes.dtype)).sum(1) / area
    j = (c.sum(1) * torch.arange(w, dtype=boxes.dtype)).sum(1) / area
    xy = torch.stack([x0 + (i + 0.5) * (x1 - x0) / h, y0 + (j + 0.5) * (y1 - y0) / w], 1)
    return torch.cat([xy, boxes[:, 2:]], 1)
