"""Detector test fixtures: every test starts from the same torch random state.

Networks built here (``CenterNet3D(...)``, ``AttitudeNet(...)``) draw their initial weights, and test inputs
``torch.randn(...)``, from torch's global generator: seeding it before each test makes their outcome the same on
every run and in any test order. A test that seeds on its own (``torch.manual_seed(k)``) overrides this.
"""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(autouse=True)
def _seed_torch():
    """``torch.manual_seed(0)`` before the test; torch's global random state is restored after it."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        yield
