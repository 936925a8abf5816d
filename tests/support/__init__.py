"""Helpers for tests that start nodes as processes or talk to them (tests/support/nodes.py)."""
