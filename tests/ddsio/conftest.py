"""Fixtures of the ddsio tests: a DDS domain of their own, on loopback only."""

from __future__ import annotations

import random

import pytest

from ddsio.config import loopback_config


@pytest.fixture
def domain_id() -> int:
    """A domain few others use: other engineers' tests may run DDS on this host at the same time."""
    return random.SystemRandom().randint(100, 230)


@pytest.fixture
def loopback() -> str:
    return loopback_config()
