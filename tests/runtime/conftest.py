"""Fixtures for runtime tests (helpers live in flow_helpers.py)."""

from __future__ import annotations

import uuid

import pytest


@pytest.fixture
def run_id() -> str:
    """A unique run id: every child process of the run carries it in its environment."""
    return f"t-{uuid.uuid4().hex[:10]}"
