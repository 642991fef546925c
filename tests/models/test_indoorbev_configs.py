"""The IndoorBEV model configs build, and the tiny one runs a scan of the indoor world's size."""
import os

import torch

import bevstack.models  # noqa: F401  (registers the components)
from bevstack.config import Config
from bevstack.registry import DETECTORS

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_full_and_tiny_models_build_and_tiny_predicts():
    full = Config.fromfile(os.path.join(ROOT, 'configs/_base_/models/indoorbev_swin.py'))
    assert DETECTORS.build(full.model).point_encoder.grid == (512, 512)
    tiny = Config.fromfile(os.path.join(ROOT, 'configs/indoorbev/indoorbev_tiny_synthetic.py'))
    det = DETECTORS.build(tiny.model).eval()
    assert det.point_encoder.grid == (128, 128) and det.head.query.num_embeddings == 20
    pts = torch.rand(3000, 4) * torch.tensor([6.0, 6.0, 2.0, 255.0]) - torch.tensor([3.0, 3.0, 0.3, 0.0])
    out = det({'points': [pts]}, mode='predict')
    assert out[0]['panoptic'].shape == (128, 128)
