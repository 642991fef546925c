"""bevstack.models (see docs/architecture.md): importing it registers every model component."""
from . import attention, backbones, depth, detectors, encoders, heads, losses, necks, temporal, utils  # noqa: F401
