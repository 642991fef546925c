"""bevstack.evaluation (see docs/architecture.md)."""
