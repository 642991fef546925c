"""bevstack.datasets (see docs/architecture.md and docs/datasets.md): info cache,
``NuScenesDataset``, transforms and collate.  The synthetic world lives in ``.synthetic``."""
from . import transforms
from .collate import collate
from .errors import DataError, SampleLoadError

__all__ = ['transforms', 'collate', 'DataError', 'SampleLoadError']
