import pytest

from uam.config import load_config


@pytest.fixture
def cfg_factory():
    def make(*overrides: str):
        return load_config(None, list(overrides))
    return make
