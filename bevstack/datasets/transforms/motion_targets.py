"""Motion targets: future/past offsets of each GT agent in the (augmented) current ego frame."""
from __future__ import annotations

from typing import Any, Dict, Optional, Sequence

import numpy as np

from bevstack.constants import DETECTION_CLASSES
from bevstack.registry import TRANSFORMS

from .filters import check_classes


@TRANSFORMS.register_module()
class MotionTargets:
    """Keep ``fut_steps`` future and ``past_steps`` past 2 Hz steps (newest past last), zero the
    invalid ones, and mask out agents whose class is not in ``classes`` (None = all).

    The info cache already stores the offsets from each agent's current centre in the current
    ego frame; the BEV augmentation rotates them with the boxes.
    """

    def __init__(self, fut_steps: int = 12, past_steps: int = 4,
                 classes: Optional[Sequence[str]] = None):
        self.fut_steps, self.past_steps = int(fut_steps), int(past_steps)
        self.classes = None if classes is None else check_classes(classes, 'MotionTargets')

    @staticmethod
    def _take(traj, mask, steps: int, newest_last: bool, where: str):
        traj, mask = np.asarray(traj, dtype=np.float64), np.asarray(mask, dtype=bool)
        if traj.shape[1] < steps:
            raise ValueError(f'MotionTargets: {where} needs {steps} steps but the info cache has '
                             f'{traj.shape[1]}; rebuild the cache or lower {where}_steps')
        sl = slice(traj.shape[1] - steps, None) if newest_last else slice(0, steps)
        traj, mask = traj[:, sl].copy(), mask[:, sl].copy()
        traj[~mask] = 0.0
        return traj, mask

    def __call__(self, results: Dict[str, Any]) -> Dict[str, Any]:
        fut, fut_mask = self._take(results['gt_traj'], results['gt_traj_mask'],
                                   self.fut_steps, False, 'fut')
        past, past_mask = self._take(results['gt_past'], results['gt_past_mask'],
                                     self.past_steps, True, 'past')
        if self.classes is not None:
            wanted = [DETECTION_CLASSES.index(c) for c in self.classes]
            agent = np.isin(np.asarray(results['gt_labels']), wanted)
            fut_mask &= agent[:, None]
            past_mask &= agent[:, None]
            fut[~fut_mask], past[~past_mask] = 0.0, 0.0
        results.update(gt_traj=fut, gt_traj_mask=fut_mask, gt_past=past, gt_past_mask=past_mask)
        return results
