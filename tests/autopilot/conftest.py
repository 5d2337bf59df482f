import random

import pytest

from uam.config import load_config


@pytest.fixture
def cfg_factory():
    def make(*overrides: str):
        return load_config(None, list(overrides))
    return make


@pytest.fixture
def free_instance():
    """A random port offset so parallel tests do not collide (ports 14030+N .. 18570+N)."""
    return random.randrange(1000, 20000)
