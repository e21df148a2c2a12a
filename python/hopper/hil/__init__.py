"""Hardware in the loop: the serial protocol's host driver, a virtual device on a pseudo-terminal,
and one control loop that runs a controller against the simulator or a device (docs/hil.md)."""

from __future__ import annotations

from .controllers import CONTROLLERS, make_controller, register_controller
from .driver import CommandRefused, DeviceConfig, DeviceDriver, DeviceFault, DeviceLost, LinkError
from .link import Link, LinkStats
from .log import RunLog, read_log
from .loop import ControlRun, SerialPlant, SimPlant, Stalled, run_control
from .robot import SimulatedRobot

__all__ = [
    "CONTROLLERS",
    "CommandRefused",
    "ControlRun",
    "DeviceConfig",
    "DeviceDriver",
    "DeviceFault",
    "DeviceLost",
    "Link",
    "LinkError",
    "LinkStats",
    "RunLog",
    "SerialPlant",
    "SimPlant",
    "SimulatedRobot",
    "Stalled",
    "make_controller",
    "read_log",
    "register_controller",
    "run_control",
]
