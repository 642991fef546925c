"""The labels folder's params.json: the label config, the cluster names and the generation stats
(written by tools/create_bev_labels.py, read by the loader, the dataset and the median cache)."""
from __future__ import annotations

import json
import os
from typing import Sequence

PARAMS_NAME = 'params.json'


def params_path(label_dir) -> str:
    return os.path.join(label_dir, PARAMS_NAME)


def read_label_params(label_dir) -> dict:
    """The folder's params.json, or {} where it has none."""
    path = params_path(label_dir)
    if not os.path.isfile(path):
        return {}
    with open(path) as f:
        return json.load(f)


def write_label_params(label_dir, config: dict, clusters: Sequence[str], stats: dict) -> None:
    with open(params_path(label_dir), 'w') as f:
        json.dump({'config': config, 'clusters': list(clusters), 'stats': stats}, f, indent=1)
