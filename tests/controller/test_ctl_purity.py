"""controller/ is a pure library: no zenoh, no pymavlink, no wall clock; config file = code defaults.

The one exception is the Zenoh node (controller/node.py, the I/O boundary that
DESIGN.md puts beside the law); no pure module may import it.
"""

from __future__ import annotations

import ast
from pathlib import Path

from uam.config import load_config
from uam.config.controller import ControllerConfig

ROOT = Path(__file__).resolve().parents[2]
FORBIDDEN_MODULES = {"zenoh", "pymavlink", "time", "datetime", "controller.node"}
IO_BOUNDARY = {"node.py"}


def test_controller_imports_no_io_and_reads_no_wall_time():
    offenders = []
    for path in sorted((ROOT / "controller").rglob("*.py")):
        if path.name in IO_BOUNDARY:
            continue
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            offenders += [
                f"{path.name}: {n}" for n in names if n in FORBIDDEN_MODULES or n.split(".")[0] in FORBIDDEN_MODULES
            ]
    assert offenders == []


def test_sitl_yaml_controller_section_equals_code_defaults():
    assert load_config().controller == ControllerConfig()
