"""bevstack.models (see docs/architecture.md)."""
