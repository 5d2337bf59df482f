"""Deprecated: the suite's one port allocator is tests/support/ports.py; use it.

This module only keeps its last importer working (tests/docker/test_compose_topology.py, in
another part of issue 12); delete it once that file imports tests.support.ports. The old
``bind(("127.0.0.1", 0))`` pickers are gone: the kernel hands such a number to the next
``bind(0)`` of any process, so a child started a moment later could find it taken.
"""

from __future__ import annotations

from tests.support.ports import free_port as free_tcp_port
from tests.support.ports import free_port as free_udp_port

__all__ = ["free_tcp_port", "free_udp_port"]
