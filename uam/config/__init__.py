"""Configuration: YAML files -> frozen, validated UamConfig (see loader.py)."""

from uam.config.loader import (
    ConfigError,
    ConfigIssue,
    config_from_mapping,
    default_config_dir,
    default_config_path,
    load_config,
    parse_overrides,
)
from uam.config.schema import UamConfig

__all__ = [
    "ConfigError",
    "ConfigIssue",
    "UamConfig",
    "config_from_mapping",
    "default_config_dir",
    "default_config_path",
    "load_config",
    "parse_overrides",
]
