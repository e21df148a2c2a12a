"""System identification: fit the model's hard-to-measure parameters to logged runs of a robot."""

from __future__ import annotations

from .fit import Identification, identify
from .log import RunLog, read_log, record_log, validate, write_log
from .plan import PLAN, plan_text
from .replay import Replayer, Response

__all__ = [
    "PLAN",
    "Identification",
    "Replayer",
    "Response",
    "RunLog",
    "identify",
    "plan_text",
    "read_log",
    "record_log",
    "validate",
    "write_log",
]
