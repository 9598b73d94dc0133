"""Helpers shared by the tests (not shipped)."""
