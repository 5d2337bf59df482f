"""Typed errors of the control library.

A refused *sample* (NaN input, time going backwards) is not an exception: the
controller keeps its last safe output and says so in its status, because the
node must keep publishing something safe. Exceptions are for programming and
configuration mistakes that no retry can fix.
"""

from __future__ import annotations


class ControllerError(Exception):
    """Base of every error raised by controller/."""


class ControllerConfigError(ControllerError, ValueError):
    """Parameters that cannot make a working law (shapes, signs, sizes)."""


class NotEngagedError(ControllerError, RuntimeError):
    """update() called before engage(): there is no e2(0) to anchor the RISE term."""


class TrajectoryError(ControllerError, ValueError):
    """A reference that cannot be evaluated (unknown kind, non-finite field, zero duration)."""
