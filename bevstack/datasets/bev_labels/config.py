"""Parameters of BEV label generation (seed 000 Sec. III-A defaults), checked on construction."""
from __future__ import annotations

from dataclasses import asdict, dataclass

from bevstack.config.errors import ConfigError

from .backproject import UNMAPPED


@dataclass(frozen=True)
class LabelConfig:
    """range: square side (m) around the ego; res: cell size (m); z_range: |z| kept around the
    camera (m); gap: the ground / ceiling gap (m, strictly greater counts); min_points per valid
    cell; smooth: mode-filter size; voxel: downsampling size (m); unmapped: 'error' or 'ignore'."""

    range: float = 20.0
    res: float = 0.1
    z_range: float = 3.0
    gap: float = 1.5
    min_points: int = 3
    smooth: int = 3
    voxel: float = 0.05
    unmapped: str = 'error'

    def __post_init__(self):
        for key in ('range', 'res', 'z_range', 'gap', 'voxel'):
            if not getattr(self, key) > 0:
                raise ConfigError(f'bev labels: {key}={getattr(self, key)} must be > 0')
        cells = self.range / self.res
        if abs(cells - round(cells)) > 1e-6:
            raise ConfigError(f'bev labels: range={self.range} is not divisible by res={self.res} '
                              f'({cells:g} cells); pick a range that is a whole number of cells')
        if int(self.min_points) < 1:
            raise ConfigError(f'bev labels: min_points={self.min_points} must be >= 1')
        if int(self.smooth) < 1 or int(self.smooth) % 2 == 0:
            raise ConfigError(f'bev labels: smooth={self.smooth} must be an odd integer >= 1 (1 = no filter)')
        if self.unmapped not in UNMAPPED:
            raise ConfigError(f'bev labels: unmapped={self.unmapped!r}: expected one of {UNMAPPED}')

    @property
    def size(self) -> int:
        """Cells per side."""
        return int(round(self.range / self.res))

    def to_dict(self) -> dict:
        return asdict(self)
