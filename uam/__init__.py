"""Shared foundation of uam-sitl: command line, configuration, frames."""

__version__ = "0.1.0"
