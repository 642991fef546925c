"""bevstack.engine (see docs/architecture.md)."""
