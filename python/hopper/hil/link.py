"""A framed, sequenced message link over any pyserial port (`serial_for_url`): counts what it rejects."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Any

import serial

from .. import _core
from .._checks import integer, real
from ..errors import ParameterError
from .messages import Message, frame


def port_url(spec: str) -> str:
    """The pyserial URL of a plant spec: `serial:///dev/pts/3` -> `/dev/pts/3`, `serial://socket://h:p`
    -> `socket://h:p`; plain paths and URLs (`loop://`, `socket://`) pass unchanged."""
    return spec[len("serial://") :] if spec.startswith("serial://") else spec


@dataclass
class LinkStats:
    """Counters of a link: frames sent and received, packets rejected by the framing (bad CRC,
    COBS, length), payloads rejected by the message codec, and sequence gaps of received frames
    (a `DeviceDriver` leaves out what came before the device's first hello: the backlog of a
    device that streamed before the host connected)."""

    tx_frames: int = 0
    rx_frames: int = 0
    rx_rejected: int = 0
    rx_invalid: int = 0
    seq_gaps: int = 0
    frames_lost: int = 0
    reconnects: int = 0

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


class Link:
    """Frames out, messages in, over a port opened with `serial.serial_for_url`. Use it directly
    for tests and tools; `DeviceDriver` adds the handshake, heartbeats and reconnects."""

    def __init__(self, url: str, *, baudrate: int = 115200, read_timeout_s: float = 0.005) -> None:
        if not isinstance(url, str) or not url:
            raise ParameterError(f"url must be a port path or pyserial URL, got {url!r}", "url")
        self.url = port_url(url)
        self.baudrate = integer("baudrate", baudrate, minimum=1)
        self.read_timeout_s = real("read_timeout_s", read_timeout_s, finite=True)
        if self.read_timeout_s < 0:
            raise ParameterError(f"read_timeout_s must be >= 0, got {read_timeout_s!r}", "read_timeout_s")
        self.port: Any = None
        self.stats = LinkStats()
        self._decoder = _core.FrameDecoder()
        self._rejected_before = 0
        self._tx_seq = 0
        self._rx_seq: int | None = None

    def open(self) -> None:
        """Opens (or reopens) the port and drops whatever was waiting in it."""
        self.close()
        # Exclusive: a second host on the port would take half of each frame from the first.
        self.port = serial.serial_for_url(
            self.url, baudrate=self.baudrate, timeout=self.read_timeout_s, write_timeout=1.0, exclusive=True
        )
        self.port.reset_input_buffer()
        self._decoder = _core.FrameDecoder()
        self._rejected_before = 0
        self._rx_seq = None

    def close(self) -> None:
        """Closes the port (never raises)."""
        if self.port is not None:
            try:
                self.port.close()
            except (OSError, serial.SerialException):
                pass
            self.port = None

    @property
    def is_open(self) -> bool:
        return self.port is not None

    def send(self, kind: int, **fields: int) -> int:
        """Sends one message; returns its sequence number. Raises serial.SerialException or
        OSError when the port is gone."""
        if self.port is None:
            raise serial.SerialException("the link is closed")
        seq = self._tx_seq
        self._tx_seq = (seq + 1) & 0xFFFF
        self.port.write(frame(kind, seq, **fields))
        self.stats.tx_frames += 1
        return seq

    def send_raw(self, data: bytes) -> None:
        """Writes bytes as they are (fault-injection tests: garbage, truncated frames)."""
        if self.port is None:
            raise serial.SerialException("the link is closed")
        self.port.write(data)

    def receive(self, timeout_s: float | None = None) -> list[Message]:
        """The messages that arrive within `timeout_s` (default: the read timeout); returns as
        soon as at least one frame ended."""
        if self.port is None:
            raise serial.SerialException("the link is closed")
        deadline = time.monotonic() + (self.read_timeout_s if timeout_s is None else timeout_s)
        out: list[Message] = []
        while True:
            data = self.port.read(max(1, self.port.in_waiting))
            if data:
                out.extend(self._decode(data))
            if out or time.monotonic() >= deadline:
                return out

    def _decode(self, data: bytes) -> list[Message]:
        out = []
        for kind, seq, payload in self._decoder.feed(data):
            self.stats.rx_frames += 1
            if self._rx_seq is not None:
                gap = (seq - self._rx_seq - 1) & 0xFFFF
                if gap:
                    self.stats.seq_gaps += 1
                    self.stats.frames_lost += gap
            self._rx_seq = seq
            try:
                out.append(Message(kind, seq, _core.decode_message(kind, payload)))
            except ValueError:
                self.stats.rx_invalid += 1
        bad = self._decoder.bad
        self.stats.rx_rejected += bad - self._rejected_before
        self._rejected_before = bad
        return out
