"""Alembic migrations of the run store; applied at start-up so a lab's database survives upgrades."""
