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
    """Per mask (K, H, W) its bounding rows / columns (None when empty; masks may overlap)."""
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


def _label(k: int, box: Tuple[slice, slice], crop: np.ndarray, min_cells: int) -> Optional[Labelled]:
    """Mask ``k`` cropped to its ``box`` -> its labelling, None without a piece of >= ``min_cells`` cells."""
    comp, n = ndimage.label(crop, EIGHT)
    sizes = np.bincount(comp.ravel(), minlength=n + 1)
    ids = np.flatnonzero(sizes[1:] >= min_cells) + 1
    return Labelled(k, box, comp, ids, sizes[ids]) if len(ids) else None


def label_pieces(masks: np.ndarray, min_cells: int) -> Iterator[Labelled]:
    """masks (K, H, W) bool -> per mask with a piece of >= ``min_cells`` cells its labelling. One
    ``ndimage.label`` per mask on its box (a loop over the masks; per piece only array lookups)."""
    for k, box in enumerate(_bounding_slices(masks)):
        lab = None if box is None else _label(k, box, masks[k][box], min_cells)
        if lab is not None:
            yield lab


def split_panoptic(panoptic: torch.Tensor, n_segments: int, min_cells: int) -> Tuple[torch.Tensor, torch.Tensor]:
    """panoptic (H, W) indices into ``n_segments`` segments (-1 none) -> the map of their pieces (pieces of one
    segment in a row, segments in order; specks -1) and per piece the segment it came from (P,). The segments
    do not overlap, so one ``find_objects`` pass gives every segment's box."""
    pan = panoptic.numpy()
    out = np.full(pan.shape, -1, np.int64)
    source = []
    for k, box in enumerate(ndimage.find_objects(pan + 1, max_label=n_segments)):
        lab = None if box is None else _label(k, box, pan[box] == k, min_cells)
        if lab is None:
            continue
        lut = np.full(lab.comp.max() + 1, -1, np.int64)  # component id -> piece index (specks, outside: -1)
        lut[lab.ids] = len(source) + np.arange(len(lab.ids))
        inside = lab.comp > 0  # only segment k's cells: another segment's cells in the box are 0
        out[lab.box][inside] = lut[lab.comp[inside]]
        source += [k] * len(lab.ids)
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
    value = [float(scores[idx[lab.k]]) * np.bincount(lab.comp.ravel(), weights=probs[lab.k][lab.box].ravel(),
                                                     minlength=lab.comp.max() + 1)[lab.ids] / lab.sizes
             for lab in found]  # per mask: its pieces' mean probabilities in one weighted bincount
    value = np.concatenate(value) if value else np.zeros(0)
    owner = np.repeat(np.arange(len(found)), [len(lab.ids) for lab in found])  # flat piece -> its mask in found
    piece_id = np.concatenate([lab.ids for lab in found]) if found else np.zeros(0, np.int64)
    best = np.argsort(-value, kind='stable')[:max_pieces]
    cells = np.zeros((len(best),) + probs.shape[1:], bool)
    for row, j in enumerate(best):
        lab = found[owner[j]]
        cells[row][lab.box] = lab.comp == piece_id[j]
    mask_query = np.array([lab.k for lab in found], np.int64)  # found mask -> its row of idx
    src = idx[torch.from_numpy(mask_query[owner[best]])]
    return dict(inst_masks=torch.from_numpy(cells), inst_labels=labels[src],
                inst_scores=torch.from_numpy(value[best]).to(scores.dtype))
