"""Each built-in component is registered in the category that says what it is (docs/architecture.md)."""
import pytest

import bevstack.models  # noqa: F401  (registers every model component)
from bevstack.registry import ATTENTION, BACKBONES, DETECTORS, ENCODERS, HEADS, MODELS, NECKS


@pytest.mark.parametrize('registry, name', [
    (HEADS, 'DepthNet'),           # a depth network is a sub-network of a head, not feature fusion
    (HEADS, 'HeatmapQueryInit'),   # the detection head's query initialisation
    (NECKS, 'FPN'), (BACKBONES, 'ResNet'), (ATTENTION, 'QuantifyAttention'),
    (ENCODERS, 'QuantifyBEVEncoder'), (DETECTORS, 'MultiTaskBEVDetector'),
])
def test_component_sits_in_its_category(registry, name):
    assert name in registry.list(), f'{name} is not in {registry.name}: {registry.list()}'


def test_moved_names_still_build_through_the_root():
    assert MODELS.get('DepthNet') is HEADS.get('DepthNet')
    assert 'DepthNet' not in NECKS.list() and 'HeatmapQueryInit' not in MODELS.list()

