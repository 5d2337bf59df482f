"""DNN-RISE (the paper's controller), RISE without the DNN, and the paper's PD baseline.

Pure library: no zenoh, no pymavlink, no wall time. Entry point:
``PositionController.from_config(cfg, kind)``; see docs/controller.md.
"""

from controller.interface import ControlInput, ControlOutput, ControlStatus
from controller.position_controller import PositionController
from controller.trajectories import ReferenceSample, from_message

__all__ = [
    "ControlInput",
    "ControlOutput",
    "ControlStatus",
    "PositionController",
    "ReferenceSample",
    "from_message",
]
