"""bevstack.datasets (see docs/architecture.md)."""
