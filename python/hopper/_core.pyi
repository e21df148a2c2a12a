"""Type stubs of the private extension module `hopper._core` (see the `hopper` package)."""

from collections.abc import Sequence
from os import PathLike
from typing import Any, final

import numpy as np
import numpy.typing as npt

__all__ = [
    "MAX_THREADS",
    "FrameDecoder",
    "HopLaw",
    "Network",
    "Params",
    "Simulator",
    "__version__",
    "check_law",
    "check_rls",
    "check_sensors",
    "decode_message",
    "encode_frame",
    "encode_message",
    "hop_many",
    "param_fields",
    "preset_names",
    "record_experiment",
    "replay",
    "settling_hop",
    "shipped_nets",
    "simulate",
    "simulate_batch",
    "stepping_loop",
]
__version__: str
#: The build of the stepping loop this CPU runs: "avx2+fma" or "portable" (same numbers).
stepping_loop: str
#: The most threads a pool may be asked for.
MAX_THREADS: int

@final
class Params:
    """The robot's physical parameters (immutable; `replace` returns a changed copy)."""

    @staticmethod
    def default() -> Params: ...
    @staticmethod
    def preset(name: str) -> Params: ...
    @staticmethod
    def from_toml_str(text: str) -> Params: ...
    @staticmethod
    def from_toml(path: str | PathLike[str]) -> Params: ...
    @staticmethod
    def preset_toml(name: str) -> str: ...
    def __reduce__(self) -> tuple[Any, tuple[str]]: ...
    def __copy__(self) -> Params: ...
    def __deepcopy__(self, _memo: Any) -> Params: ...
    def replace(self, **changes: float | str) -> Params: ...
    def to_dict(self) -> dict[str, float | str]: ...
    def to_toml(self) -> str: ...
    def __getattr__(self, name: str) -> Any: ...
    def __dir__(self) -> list[str]: ...
    def __eq__(self, value: object, /) -> bool: ...

def preset_names() -> list[str]: ...
def settling_hop(
    heights: npt.NDArray[np.float64],
    setpoints: npt.NDArray[np.float64],
    start: int = 0,
    relative: float = 0.05,
    absolute_m: float = 0.01,
) -> int | None: ...
def param_fields() -> list[dict[str, Any]]: ...
def simulate(
    params: Params,
    hops: int,
    controls: npt.NDArray[np.float64],
    *,
    controller: Any = None,
    timing: str = "stroke",
    control_variable: str | None = None,
    rtol: float = 1e-6,
    atol: list[float] | None = None,
    method: str = "auto",
    initial_foot_height_m: float = 0.0,
    initial_stroke_m: float | None = None,
    exhaust_delay_after_liftoff_s: float = 0.0,
    hop_timeout_s: float = 5.0,
    max_time_s: float | None = None,
    max_steps_per_hop: int = 200_000,
    max_events_per_instant: int = 64,
    record: bool = False,
    sensors: tuple[float, float, float, float] | None = None,
    seed: int = 0,
) -> dict[str, Any]: ...
def simulate_batch(
    params_list: list[Params],
    hops: int,
    controls: list[list[float]],
    *,
    controller: dict[str, Any] | None = None,
    timing: str = "stroke",
    control_variable: str | None = None,
    rtol: float = 1e-6,
    atol: list[float] | None = None,
    method: str = "auto",
    initial_foot_height_m: list[float] = ...,
    exhaust_delay_after_liftoff_s: list[float] = ...,
    hop_timeout_s: float = 5.0,
    threads: int = 0,
) -> list[dict[str, Any]]: ...

@final
class Simulator:
    """A robot stepped hop by hop or up to a time."""

    def __new__(
        cls,
        params: Params,
        *,
        timing: str = "stroke",
        control_variable: str | None = None,
        rtol: float = 1e-6,
        atol: float | Sequence[float] | None = None,
        method: str = "auto",
        initial_foot_height_m: float = 0.0,
        initial_stroke_m: float | None = None,
        exhaust_delay_after_liftoff_s: float = 0.0,
        hop_timeout_s: float = 5.0,
        max_steps_per_hop: int = 200_000,
        max_events_per_instant: int = 64,
        sensors: Any = None,
        seed: int | None = None,
        stop_on_command: bool = False,
    ) -> Simulator: ...
    def begin_hop(self, control: float | None) -> float: ...
    def set_control(self, control: float) -> float | None: ...
    def advance_to(self, t_s: float) -> tuple[str, dict[str, Any] | None]: ...
    def finish_hop(self) -> dict[str, Any] | None: ...
    def hop(self, control: float | None) -> dict[str, Any] | None: ...
    @property
    def time_s(self) -> float: ...
    @property
    def state(self) -> npt.NDArray[np.float64]: ...
    @property
    def stroke_m(self) -> float: ...
    @property
    def foot_height_m(self) -> float: ...
    @property
    def valve(self) -> int: ...
    @property
    def commanded_valve(self) -> int: ...
    @property
    def ground_contact(self) -> bool: ...
    @property
    def failed(self) -> bool: ...
    @property
    def in_hop(self) -> bool: ...
    def set_valve_now(self, valve: int) -> None: ...

def encode_frame(kind: int, seq: int, payload: bytes) -> bytes: ...
def encode_message(kind: int, fields_dict: dict[str, int]) -> bytes: ...
def decode_message(kind: int, payload: bytes) -> dict[str, int]: ...

@final
class HopLaw:
    """A built-in controller stepped one hop at a time."""

    def __new__(cls, spec: dict[str, Any], params: Params, control_variable: str = "stroke") -> HopLaw: ...
    def control(
        self,
        index: int,
        measured_apex_m: float | None = None,
        apex_time_s: float = 0.0,
        applied_control: float | None = None,
    ) -> float: ...
    def setpoint(self, index: int, start_s: float = 0.0) -> float: ...

def shipped_nets() -> dict[str, bytes]: ...

@final
class Network:
    """A trained inverse-dynamics net parsed from safetensors bytes."""

    def __new__(cls, data: bytes) -> Network: ...
    def predict(self, inputs: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]: ...
    @property
    def inputs(self) -> list[str]: ...
    @property
    def control_variable(self) -> str: ...
    @property
    def layer_sizes(self) -> list[int]: ...
    @property
    def metadata(self) -> dict[str, str]: ...
    def to_bytes(self) -> bytes: ...

@final
class FrameDecoder:
    """Streaming decoder of serial frames."""

    def __new__(cls) -> FrameDecoder: ...
    def feed(self, data: bytes) -> list[tuple[int, int, bytes]]: ...
    @property
    def good(self) -> int: ...
    @property
    def bad(self) -> int: ...
    @property
    def last_error(self) -> str | None: ...

def check_law(spec: dict[str, Any]) -> None: ...
def check_rls(forgetting: float, initial_covariance: float) -> None: ...
def check_sensors(
    ir_rate_hz: float, ir_noise_m: float, ir_cutoff_hz: float, encoder_resolution_m: float
) -> None: ...
def hop_many(
    simulators: list[Simulator], controls: list[float], threads: int = 0
) -> list[dict[str, Any] | None]: ...
def replay(
    params_list: list[Params],
    sample_times_s: npt.NDArray[np.float64],
    valve_times_s: npt.NDArray[np.float64],
    valve_states: npt.NDArray[np.int64],
    restart_times_s: npt.NDArray[np.float64],
    restart_motion: npt.NDArray[np.float64],
    *,
    initial_foot_height_m: float = 0.0,
    initial_stroke_m: float | None = None,
    initial_valve: int = 0,
    rtol: float = 1e-8,
    threads: int = 0,
    motion_each: npt.NDArray[np.float64] | None = None,
    initial_heights_m: list[float] | None = None,
) -> tuple[npt.NDArray[np.float64], list[str | None]]: ...
def record_experiment(
    params: Params,
    experiment: str,
    *,
    duration_s: float,
    height_m: float = 0.2,
    controls: list[float] = ...,
    sensors: tuple[float, float, float, float],
    seed: int = 0,
) -> dict[str, Any]: ...
