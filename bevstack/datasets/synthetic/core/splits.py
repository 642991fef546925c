"""Scene names of a synthetic world from the devkit's own split lists."""
from __future__ import annotations


def split_scene_names(version: str, scenes: int, split: str = 'all') -> list:
    """Scene names from the devkit's own split lists, filling train and val in proportion
    (``split='train'`` / ``'val'``: that list's first ``scenes`` names only)."""
    from nuscenes.utils import splits
    if version.endswith('mini'):
        train, val = splits.mini_train, splits.mini_val
    elif version.endswith('trainval'):
        train, val = splits.train, splits.val
    elif version.endswith('test'):
        return list(splits.test[:scenes])
    else:
        raise ValueError(f'version {version!r}: expected a name ending in mini, trainval or test '
                         '(the devkit picks the split lists by that suffix)')
    if split in ('train', 'val'):
        names = train if split == 'train' else val
        if scenes > len(names):
            raise ValueError(f'--scenes {scenes}: the {version} {split} list has only {len(names)} scene names')
        return list(names[:scenes])
    if split != 'all':
        raise ValueError(f"split {split!r}: expected 'all', 'train' or 'val'")
    if scenes > len(train) + len(val):
        raise ValueError(f'--scenes / --rooms {scenes}: {version} has only {len(train) + len(val)} scene names; '
                         'pass --version v1.0-trainval for more (its splits are train / val)')
    n_val = 0 if scenes < 2 else max(1, int(round(scenes * len(val) / (len(train) + len(val)))))
    n_train = scenes - n_val
    return list(train[:n_train]) + list(val[:n_val])
