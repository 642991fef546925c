"""bevstack.models (see docs/architecture.md): importing it registers every model component."""
from . import attention, backbones, detectors, encoders, heads, losses, necks, temporal, utils  # noqa: F401
