"""Fixtures for the policy tests (helpers live in policy_helpers.py)."""

from __future__ import annotations

import pytest
import torch

from policy_helpers import tiny_config

torch.set_num_threads(1)  # 2 shared cores: oversubscription is 7x slower


@pytest.fixture
def tiny():
    return tiny_config
