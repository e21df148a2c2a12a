"""Hardware in the loop over a real pseudo-terminal: the virtual device in a subprocess, the host
driver and control loop against it, compared with the simulator directly; link faults."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest
import serial
from ctrl_c import interrupt

import hopper
from hopper.control import Sensors
from hopper.hil import (
    ControlRun,
    DeviceDriver,
    Link,
    RunLog,
    SerialPlant,
    SimPlant,
    SimulatedRobot,
    make_controller,
    read_log,
    register_controller,
    run_control,
)
from hopper.hil import messages as m
from hopper.hil.device import VirtualDevice, make_robot, open_pty
from hopper.hil.driver import CommandRefused, DeviceConfig, LinkError

SPEED = 5.0
PARAMS = hopper.Params.default()
IR_NOISE_M = 0.002


class Device:
    """A `hopper hil --pty` subprocess; `path` is the port it printed first. Like `ThreadDevice`
    pauses its clock long after an apex for the next command (`--hold-ms 2000`, not the default
    50 ms), so a host slowed by a loaded machine does not make a hop fly with the last control:
    the hops are the ones commanded, and the same as the simulator's."""

    def __init__(self, *args: str) -> None:
        cmd = [sys.executable, "-m", "hopper.cli", "hil", "--pty", "--speed", str(SPEED), "--json"]
        cmd += ["--hold-ms", "2000", *args]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert self.proc.stdout is not None
        self.path = self.proc.stdout.readline().strip()
        assert self.path.startswith("/dev/"), self.proc.stderr.read() if self.proc.stderr else ""

    def summary(self) -> dict[str, object]:
        """Stops the device (SIGTERM) and returns its JSON summary."""
        self.proc.send_signal(signal.SIGTERM)
        out, err = self.proc.communicate(timeout=10)
        assert self.proc.returncode == 0, err
        result: dict[str, object] = json.loads(out.strip().splitlines()[-1])
        return result

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.communicate(timeout=10)


@pytest.fixture
def device() -> Iterator[Device]:
    dev = Device()
    yield dev
    dev.kill()


# A watchdog that a loaded test machine does not trip by itself (the device shares the host's GIL,
# or with `device`, the CPUs): every test whose subject is not the watchdog configures this one.
LENIENT = DeviceConfig(watchdog_ms=2000)
LENIENT_CLI = ["--watchdog-ms", str(LENIENT.watchdog_ms)]  # the same for `hopper control`


class ThreadDevice:
    """A virtual device on a pty in a thread of the test process (`cls` may inject faults);
    `reboot()` restarts it on the same pty, as a device reset leaves the host's port open. It
    pauses its clock long after an apex for the next command (`hold_ms`), so a slow host does not
    make a hop fly with the last control: the hops are the ones commanded."""

    def __init__(self, cls: type[VirtualDevice] = VirtualDevice, **options: Any) -> None:
        self.cls, self.options = cls, {"speed": SPEED, "hold_ms": 2000.0, **options}
        self.master, self.slave, self.path = open_pty()
        self.devices: list[VirtualDevice] = []
        self.threads: list[threading.Thread] = []
        self.boot()

    @property
    def device(self) -> VirtualDevice:
        return self.devices[-1]

    def boot(self) -> None:
        robot = make_robot(PARAMS, "stroke", 0, Sensors())
        self.devices.append(self.cls(self.master, robot, **self.options))
        self.threads.append(threading.Thread(target=self.device.run, daemon=True))
        self.threads[-1].start()

    def halt(self) -> None:
        self.device.stop()
        self.threads[-1].join(timeout=10)

    def reboot(self) -> None:
        self.halt()
        self.boot()

    def close(self) -> None:
        self.device.stop()
        self.threads[-1].join(timeout=10)
        os.close(self.master)
        os.close(self.slave)


@pytest.fixture
def thread_device() -> Iterator[ThreadDevice]:
    dev = ThreadDevice()
    yield dev
    dev.close()


def pd(setpoint: float = 0.2) -> object:
    return make_controller("pd", PARAMS, setpoint)


def assert_continuous_clock(t_s: np.ndarray, period_s: float = 0.002) -> None:
    """The log's time only goes forward, in steps of about a telemetry period (a reconnect or a
    reboot may leave a short gap: never the 4295 s of a false 32-bit wrap)."""
    steps = np.diff(t_s)
    assert np.all(steps > 0) and steps.max() < 1.0, steps.max()
    assert np.median(steps) == pytest.approx(period_s, abs=1e-6)


def test_closed_loop_on_the_virtual_device_matches_the_simulator(device: Device, tmp_path: Path) -> None:
    log_path = tmp_path / "run.parquet"
    with RunLog(log_path, source="serial") as log:
        serial_run = run_control(SerialPlant(device.path, LENIENT), pd(), 20, log=log)
    # Stopped at once: the host has closed the port, so from now on the device's telemetry backs up
    # and is dropped (counted in tx_dropped) however well the run went.
    summary = device.summary()
    sim_run = run_control(SimPlant(PARAMS), pd(), 20)
    assert serial_run.status == "ok" and serial_run.n_hops == 20
    # The same robot and sensor seed: the apex heights agree far inside the sensor noise.
    diff = np.abs(serial_run.hops["measured_apex_m"] - sim_run.hops["measured_apex_m"])
    assert diff.max() < 0.25 * IR_NOISE_M, diff
    assert np.all(np.abs(serial_run.hops["measured_apex_m"][-5:] - 0.2) < 0.01)
    # A clean run: no gap, nothing rejected, every sample logged in time order.
    stats = serial_run.stats
    assert stats["seq_gaps"] == 0 and stats["frames_lost"] == 0 and stats["rx_rejected"] == 0
    samples, hops, meta = read_log(log_path)
    assert meta["hopper_log_version"] == "1" and meta["source"] == "serial"
    assert samples["t_s"].size == serial_run.samples > 20 * 0.25 * 500
    assert np.all(np.diff(samples["t_s"]) > 0)
    # Samples every 2 ms, one at each valve command of the hop cycle, at its time (two a hop),
    # and one at each apex, where the device waits for the next command (hold_ms).
    t = samples["t_s"]
    ticks = np.abs(t / 0.002 - np.round(t / 0.002)) < 1e-3
    at_apex = np.isin(np.round(t * 1e6), np.round(hops["apex_time_s"] * 1e6)) & ~ticks
    changed = np.r_[False, np.diff(samples["valve"]) != 0]
    at_command = ~ticks & ~at_apex
    assert np.all(changed[at_command]) and 2 * 19 <= np.count_nonzero(at_command) <= 2 * 21
    assert 19 <= np.count_nonzero(at_apex) <= 20
    assert set(np.unique(samples["valve"])) <= {0, 1, 2} and 1 in samples["valve"]
    np.testing.assert_array_equal(hops["index"], np.arange(20))
    np.testing.assert_allclose(hops["measured_apex_m"], serial_run.hops["measured_apex_m"])
    assert summary["rx_rejected"] == 0 and summary["tx_dropped"] == 0 and summary["faults"] == []


def test_frames_queued_before_the_host_connected_are_not_counted_as_lost(
    device: Device, tmp_path: Path
) -> None:
    """A device streams from boot: connecting to one that has run for a while (the README's
    order: `hopper hil --pty` first), the host reads what was queued for it, then the frames it
    sends now. The gap between them, and the partial frame the port opened in, happened before the
    connection: no loss on this link (it used to report thousands of frames lost), and none of
    them goes to the log."""
    time.sleep(3.0)  # 15 s of device time at SPEED 5: the pty and the device's queue fill up
    for k in range(2):  # the second run: the device as the first run left it (disarmed, vented)
        with RunLog(tmp_path / f"run{k}.parquet", source="serial") as log:
            run = run_control(SerialPlant(device.path, LENIENT), pd(), 3, log=log)
        assert run.status == "ok" and run.n_hops == 3
        stats = run.stats
        assert stats["seq_gaps"] == 0 and stats["frames_lost"] == 0 and stats["rx_rejected"] == 0, stats
        assert stats["rx_frames"] > 3 * 0.25 * 500
        # The log starts with this connection (no stretch of the past, no jump in time), the
        # robot standing: a vented robot came to rest on its bottom stop, not on trapped air.
        samples = read_log(tmp_path / f"run{k}.parquet")[0]
        assert np.diff(samples["t_s"]).max() < 0.01
        assert abs(samples["stroke_m"][0]) < 1e-3, samples["stroke_m"][:3]
        time.sleep(1.0)


def test_garbled_truncated_and_random_bytes_are_rejected_and_the_link_survives(device: Device) -> None:
    driver = DeviceDriver(device.path, LENIENT)
    driver.connect()
    good = m.frame(m.HEARTBEAT, 500, host_time_ms=1)
    garbled = bytearray(good)
    garbled[3] ^= 0x55
    rng = np.random.default_rng(1)
    noise = rng.integers(1, 256, size=3000, dtype=np.uint8).tobytes()  # no delimiter: one overrun
    driver.link.send_raw(bytes(garbled) + good[:-4] + b"\x00" + noise + b"\x00")
    # A valid frame of a kind v1 does not have (refused with an ack), and a heartbeat split
    # across two writes (reassembled).
    driver.link.send_raw(hopper._core.encode_frame(0x20, 501, b"") + good[:5])
    driver.link.send_raw(good[5:])
    driver.command(0, 0.13, 0.2)
    hop = driver.wait_hop(0)
    assert hop["control"] == pytest.approx(0.13) and hop["measured_apex_m"] > 0.1
    driver.stop()
    summary = device.summary()
    # garbled, truncated, the overrun; the unknown kind is a valid frame, refused with an ack.
    assert summary["rx_rejected"] == 3
    assert summary["rx_refused"] >= 1 and summary["faults"] == []


def receive_frames(link: Link, n: int) -> list[m.Message]:
    """The next `n` messages on `link` (fewer if they do not come within 10 s)."""
    received: list[m.Message] = []
    deadline = time.monotonic() + 10.0
    while len(received) < n and time.monotonic() < deadline:
        received += link.receive(0.05)
    return received


def test_host_side_rejects_garbage_over_a_loopback_port() -> None:
    link = Link("loop://")
    link.open()
    good = m.frame(m.ACK, 7, acked_kind=6, status=0, acked_seq=1)
    link.send_raw(
        b"\x13\x37\x00" + good[:-3] + b"\x00" + good + m.frame(m.ACK, 9, acked_kind=6, status=0, acked_seq=2)
    )
    link.send_raw(
        m.frame(m.TELEMETRY, 10, t_us=0, stroke_um=0, body_height_um=0, valve=0, flags=0, hop_index=0)
    )
    received = receive_frames(link, 3)
    assert [(r.kind, r.seq) for r in received] == [(m.ACK, 7), (m.ACK, 9), (m.TELEMETRY, 10)]
    assert link.stats.rx_rejected == 2 and link.stats.seq_gaps == 1 and link.stats.frames_lost == 1
    link.close()


def test_sequence_numbers_wrap_at_2_to_the_16_without_counting_a_gap() -> None:
    link = Link("loop://")
    link.open()
    try:
        wrap = [65533, 65534, 65535, 0, 1]
        for seq in wrap:
            link.send_raw(m.frame(m.HEARTBEAT, seq, host_time_ms=seq))
        assert [r.seq for r in receive_frames(link, len(wrap))] == wrap
        assert link.stats.seq_gaps == 0 and link.stats.frames_lost == 0
        # A gap across the wrap counts the frames it lost: 65534 -> 1 skips 65535 and 0.
        link.open()  # a new connection: no gap to the frames before it
        for seq in (65534, 1):
            link.send_raw(m.frame(m.HEARTBEAT, seq, host_time_ms=seq))
        assert [r.seq for r in receive_frames(link, 2)] == [65534, 1]
        assert link.stats.seq_gaps == 1 and link.stats.frames_lost == 2
    finally:
        link.close()


def test_frames_failing_their_crc_do_not_feed_the_watchdog(thread_device: ThreadDevice) -> None:
    """A host (or a noisy line) that sends only garbage is as good as silent: the watchdog trips."""
    driver = DeviceDriver(thread_device.path, DeviceConfig(watchdog_ms=100))
    driver.connect()
    good = m.frame(m.HEARTBEAT, 99, host_time_ms=0)
    bad = bytearray(good)
    bad[1] ^= 0x10  # one bit flipped in the body: the CRC no longer matches
    rejected = thread_device.device.stats.rx_rejected
    for _ in range(60):  # 600 ms of bad frames, one every 10 ms
        driver.link.port.write(bytes(bad))
        time.sleep(0.01)
    try:
        assert thread_device.device.stats.rx_rejected >= rejected + 30
        assert thread_device.device.stats.faults == [m.FAULT_WATCHDOG]
        assert not thread_device.device.armed
    finally:
        driver.stop()


def test_a_silent_host_trips_the_watchdog_and_the_fault_stays_latched(device: Device) -> None:
    samples: list[object] = []
    driver = DeviceDriver(device.path, on_telemetry=samples.append)
    driver.connect()
    driver.command(0, 0.13, 0.2)
    driver.wait_hop(0)
    driver.command(1, 0.13, 0.2)
    time.sleep(0.5)  # the host stops sending: no frame for 500 ms
    samples.clear()
    for _ in range(40):
        driver.poll(0.005)
    assert len(driver.events.faults) == 1
    fault = driver.events.faults[0]
    assert fault["code"] == m.FAULT_WATCHDOG and fault["valve"] == m.VALVE_EXHAUST
    # ms of silence when it tripped: never before the 200 ms watchdog time; after it by a tick of
    # the device's loop, or on a loaded machine by however long the device process waited for a CPU
    # (hundreds of ms under load). The host's silence lasts about 500 ms (its next heartbeat ends
    # it), so < 1000 still rejects a trip counted from the wrong frame or a detail in other units.
    assert 200 <= fault["detail"] < 1000
    after = [s for s in samples if s.flags & m.FLAG_FAULT]  # type: ignore[attr-defined]
    assert after and all(s.valve == m.VALVE_EXHAUST and not s.flags & m.FLAG_ARMED for s in after)  # type: ignore[attr-defined]
    # Latched: commands are refused until the host arms again.
    driver.command(2, 0.13, 0.2)
    for _ in range(20):
        driver.poll(0.005)
    assert (m.COMMAND, m.STATUS_NOT_ARMED) in driver.events.refused
    assert driver._request(m.ARM) == m.STATUS_OK
    driver.command(2, 0.13, 0.2)
    assert driver.wait_hop(2)["measured_apex_m"] > 0.1
    driver.stop()
    assert device.summary()["faults"] == [m.FAULT_WATCHDOG]


def test_commands_and_configuration_are_clamped(device: Device) -> None:
    # The watchdog's clamp on the host (no port opened): the device's 50 ms, not the 10 ms asked.
    assert DeviceDriver(device.path, DeviceConfig(watchdog_ms=10)).heartbeat_s == pytest.approx(0.050 / 4)
    # The rest on a link that runs, with the lenient watchdog (a 50 ms one trips on a loaded machine).
    config = DeviceConfig(telemetry_rate_hz=5000, watchdog_ms=LENIENT.watchdog_ms, limits=(0.0, 1.0))
    samples: list[Any] = []
    driver = DeviceDriver(device.path, config, on_telemetry=samples.append)
    driver.connect()
    driver.command(0, 0.5, 0.2)  # far beyond the stroke range
    hop = driver.wait_hop(0)
    assert hop["control"] == pytest.approx(PARAMS.control_stroke_max_m)
    assert driver.events.clamped_commands == 1
    # The device's clock goes on at the new rate (1000 Hz, clamped): no reboot seen, no jump.
    assert driver.events.device_resets == 0 and driver.stats.reconnects == 0
    assert_continuous_clock(np.array([s.t_s for s in samples[-100:]]), 0.001)
    driver.stop()


def test_a_device_that_disappears_ends_the_run_cleanly_with_the_log_kept(
    device: Device, tmp_path: Path
) -> None:
    log_path = tmp_path / "run.csv"

    def unplug(hop: dict[str, object]) -> None:
        if hop["index"] == 3:
            device.proc.kill()

    plant = SerialPlant(device.path, LENIENT, reconnect_timeout_s=0.3)
    with RunLog(log_path, source="serial") as log:
        run = run_control(plant, pd(), 50, log=log, on_hop=unplug)
    assert run.status.startswith("device lost") and run.n_hops == 4
    samples, hops, _ = read_log(log_path)
    np.testing.assert_array_equal(hops["index"], [0, 1, 2, 3])
    # Every sample up to the last apex: the device was killed while it waited at that apex for the
    # next command (its clock paused after the apex's sample, the tick's own not sent yet).
    assert samples["t_s"].size == run.samples and samples["t_s"][-1] >= hops["apex_time_s"][-1] - 1e-6
    assert not plant.driver.link.is_open


def test_the_host_reconnects_to_a_restarted_device(tmp_path: Path) -> None:
    link = tmp_path / "hopper-device"
    devices = [Device("--pty-link", str(link))]

    def restart(hop: dict[str, object]) -> None:
        if hop["index"] == 2:
            devices[0].kill()
            devices.append(Device("--pty-link", str(link)))

    try:
        plant = SerialPlant(str(link), LENIENT, reconnect_timeout_s=5.0)
        with RunLog(tmp_path / "run.csv", source="serial") as log:
            run = run_control(plant, pd(), 6, log=log, on_hop=restart)
        assert run.status == "ok" and run.n_hops == 6
        assert run.stats["reconnects"] == 1
        assert np.all(run.hops["measured_apex_m"] > 0.1)
        assert os.path.realpath(link) == devices[-1].path
        # The log's time goes on across the restart (the new device's clock starts again at 0),
        # and the hop times are on the same clock.
        samples, hops, _ = read_log(tmp_path / "run.csv")
        assert_continuous_clock(samples["t_s"])
        assert np.all(np.diff(hops["apex_time_s"]) > 0)
        # The last apex's own tick may not have sent its sample: the device waited there for a
        # next command that never came.
        assert (
            samples["t_s"][0] < hops["apex_time_s"][0]
            and hops["apex_time_s"][-1] <= samples["t_s"][-1] + 0.002
        )
    finally:
        for d in devices:
            d.kill()


def test_a_command_lost_with_the_port_is_sent_again_after_the_reconnect(thread_device: ThreadDevice) -> None:
    """The port goes away as a hop's command is sent: the driver reconnects (hello, configure, arm)
    and sends the command again, so the hop flies with its control rather than the wait timing
    out on a device that stands idle, armed, without a command."""
    driver = DeviceDriver(thread_device.path, LENIENT)
    driver.connect()
    try:
        port = driver.link.port

        def unplugged(data: bytes) -> int:
            raise serial.SerialException("write failed: [Errno 5] Input/output error")

        port.write = unplugged  # as pyserial reports a USB port that went away
        driver.command(0, 0.13, 0.2)
        assert driver.stats.reconnects == 1 and driver.link.port is not port
        hop = driver.wait_hop(0, timeout_s=10.0)
        assert hop["index"] == 0 and hop["measured_apex_m"] > 0.1
        assert hop["control"] == pytest.approx(0.13) and hop["setpoint_m"] == pytest.approx(0.2)
        assert thread_device.device.stats.hops == 1
    finally:
        driver.stop()


def test_the_control_command_on_both_plants(device: Device, tmp_path: Path) -> None:
    from hopper.cli import main

    for plant, name in (("sim", "sim.parquet"), (f"serial://{device.path}", "serial.csv")):
        log = tmp_path / name
        out = subprocess.run(
            [
                sys.executable,
                "-m",
                "hopper.cli",
                "control",
                "--plant",
                plant,
                "--hops",
                "3",
                "--log",
                str(log),
            ]
            + ["--plot", str(tmp_path / "apex.png"), "--json", *LENIENT_CLI],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert out.returncode == 0, out.stderr
        summary = json.loads(out.stdout)
        assert summary["status"] == "ok" and len(summary["measured_apex_m"]) == 3
        assert read_log(log)[1]["index"].size == 3
    assert (tmp_path / "apex.png").stat().st_size > 10_000
    assert main(["control", "--controller", "nope"]) == 2
    assert main(["hil"]) == 2


def test_a_run_on_a_log_of_earlier_runs_counts_only_its_own_rows(tmp_path: Path) -> None:
    class Interrupting:
        def control(self, index: int, last: dict[str, Any] | None) -> float:
            raise KeyboardInterrupt

    with RunLog(tmp_path / "runs.csv", source="sim") as log:
        first = run_control(SimPlant(PARAMS), make_controller("pd", PARAMS, 0.2), 2, log=log)
        assert first.n_hops == 2 and first.samples == log.n_samples > 0
        second = run_control(SimPlant(PARAMS), make_controller("pd", PARAMS, 0.2), 1, log=log)
        assert second.n_hops == 1 and second.samples == log.n_samples - first.samples
        with pytest.raises(hopper.InterruptedRun) as info:
            run_control(SimPlant(PARAMS), Interrupting(), 3, log=log)
    run = info.value.result
    assert run.n_hops == 0 and run.samples == log.n_samples - first.samples - second.samples  # type: ignore[attr-defined]


class CtrlCAfterHop(RunLog):
    """A log that raises KeyboardInterrupt once its `interrupt_at`-th hop row is written: a Ctrl-C
    between logging a hop and the loop counting it."""

    interrupt_at: int | None = None

    def hop(self, record: dict[str, Any]) -> None:
        super().hop(record)
        if self.n_hops == self.interrupt_at:
            raise KeyboardInterrupt


def test_ctrl_c_just_after_a_hop_is_logged_keeps_it_on_a_log_of_earlier_runs(tmp_path: Path) -> None:
    path = tmp_path / "runs.csv"
    with CtrlCAfterHop(path, source="sim") as log:
        first = run_control(SimPlant(PARAMS), pd(), 2, log=log)
        log.interrupt_at = log.n_hops + 3  # the third hop of the next run
        with pytest.raises(hopper.InterruptedRun) as info:
            run_control(SimPlant(PARAMS), pd(), 10, log=log)
    run = info.value.result
    assert isinstance(run, ControlRun)
    hops = read_log(path)[1]
    # The interrupted run's result holds the hops the log has of it: all three.
    assert first.n_hops == 2 and hops["index"].size == 5
    assert run.status == "interrupted" and run.n_hops == 3
    np.testing.assert_array_equal(run.hops["index"], hops["index"][2:])
    np.testing.assert_allclose(run.hops["measured_apex_m"], hops["measured_apex_m"][2:])


def test_a_parquet_log_writes_its_samples_to_disk_at_each_hop(tmp_path: Path) -> None:
    """A row group at each hop: what a run sampled up to its last hop is in the file while the
    run goes, not held in memory until the log closes."""
    path = tmp_path / "run.parquet"
    counts = (3, 5, 2, 4)  # samples before each of three hops, then before the close
    k = 0
    with RunLog(path, source="sim") as log:
        for hop, n in enumerate(counts):
            for _ in range(n):
                assert log.sample(0.002 * k, 0.01, 0.3, m.VALVE_SUPPLY, hop, k)
                k += 1
            if hop < 3:
                size = path.stat().st_size
                log.hop({"index": hop})
                assert path.stat().st_size > size, f"hop {hop}: its samples are not on disk"
    meta = pq.ParquetFile(path).metadata
    assert [meta.row_group(i).num_rows for i in range(meta.num_row_groups)] == list(counts)
    samples = read_log(path)[0]
    np.testing.assert_array_equal(samples["seq"], np.arange(sum(counts)))


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_a_log_drops_a_sample_at_a_repeated_or_earlier_time(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"run{suffix}"
    with RunLog(path, source="sim") as log:
        assert log.sample(1.0, 0.01, 0.3, m.VALVE_SUPPLY, 0, 0)
        assert not log.sample(1.0, 0.02, 0.4, m.VALVE_EXHAUST, 0, 1)  # the same time again
        assert not log.sample(0.998, 0.02, 0.4, m.VALVE_EXHAUST, 0, 2)  # an earlier one
        assert log.sample(1.002, 0.03, 0.5, m.VALVE_CLOSED, 0, 3)
        assert log.n_samples == 2
    samples = read_log(path)[0]
    np.testing.assert_array_equal(samples["t_s"], [1.0, 1.002])
    np.testing.assert_array_equal(samples["seq"], [0, 3])


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_a_ctrl_c_while_a_row_is_written_is_held_until_it_is_counted(
    tmp_path: Path, suffix: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A Ctrl-C that arrives after a row reached the file but before the log counted it would
    # leave an interrupted run's summary a row short of its log: the log holds it until then.
    from hopper.hil import log as log_module

    real_add = log_module._Table.add

    def add_then_ctrl_c(table: Any, row: tuple[Any, ...]) -> None:
        real_add(table, row)
        signal.raise_signal(signal.SIGINT)

    path = tmp_path / f"run{suffix}"
    with RunLog(path, source="sim") as log:
        monkeypatch.setattr(log_module._Table, "add", add_then_ctrl_c)
        with pytest.raises(KeyboardInterrupt):
            log.sample(1.0, 0.01, 0.3, m.VALVE_SUPPLY, 0, 0)
        assert log.n_samples == 1
        with pytest.raises(KeyboardInterrupt):
            log.hop({"index": 0, "control": 0.13})
        assert log.n_hops == 1
        monkeypatch.undo()
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    samples, hops, _ = read_log(path)
    assert samples["t_s"].size == 1 and hops["index"].size == 1


def test_the_sim_plant_with_a_stepped_law_is_simulate_with_the_builtin_law(tmp_path: Path) -> None:
    from hopper.control import PD, Sensors

    with RunLog(tmp_path / "run.parquet", source="sim") as log:
        run = run_control(SimPlant(PARAMS), make_controller("pd", PARAMS, 0.2), 12, log=log)
    ref = hopper.simulate(PARAMS, hops=12, control=PD(setpoint=0.2), sensors=Sensors(), seed=0)
    np.testing.assert_allclose(run.hops["control"], ref.hops["control"], atol=1e-5)
    np.testing.assert_allclose(run.hops["measured_apex_m"], ref.hops["measured_apex_m"], atol=2e-5)
    # The plant flies on from each apex as the simulator does (a robot held there until the next
    # sample would fall behind by up to a sample period per hop: 12 ms over these 12 hops). Its
    # clock is one sample ahead: the robot rests for the first one, as on a device.
    for key in ("apex_time_s", "touchdown_time_s", "liftoff_time_s"):
        np.testing.assert_allclose(run.hops[key][1:] - 0.002, ref.hops[key][1:], atol=1e-4, err_msg=key)
    # The log: the 2 ms ticks, and a sample at each valve command of the hop cycle, at its time.
    samples = read_log(tmp_path / "run.parquet")[0]
    t_log, valve_log = samples["t_s"], samples["valve"]
    assert np.all(np.diff(t_log) > 0)
    ticks = np.abs(t_log / 0.002 - np.round(t_log / 0.002)) < 1e-6
    changed = np.r_[False, np.diff(valve_log) != 0]
    commands = np.sort(np.r_[ref.hops["pressurise_time_s"][1:], ref.hops["exhaust_time_s"]]) + 0.002
    np.testing.assert_allclose(t_log[~ticks], commands[commands < t_log[-1]], atol=1e-4)
    assert np.all(changed[~ticks]), "a sample between ticks is a command's"
    # On the ticks the valve changes once: the first command, taken at the first tick.
    assert np.flatnonzero(changed & ticks).tolist() == [1] and t_log[1] == 0.002
    assert math.isnan(run.hops["touchdown_time_s"][0]), "a device reports no touchdown for a hop from rest"


class Fixed:
    """A controller that plays a fixed list of controls."""

    def __init__(self, controls: list[float]) -> None:
        self.controls = controls

    def control(self, index: int, last_hop: object) -> float:
        return self.controls[index]


DUTIES = [0.5, 0.5, 1.0, 0.5, 1.0, 0.5]  # low hops: 26-107 ms from apex to touchdown


@pytest.mark.parametrize("rate_hz", [10.0, 2.0, 500.0])
def test_at_any_telemetry_rate_the_sim_plant_gives_each_hop_its_control(rate_hz: float) -> None:
    """The plant stops the robot at each apex for the next control, however long its sample
    period: even at 10 Hz or 2 Hz each hop flies the control it was given, as in `simulate`."""
    plant = SimPlant(PARAMS, control_variable="duty", rate_hz=rate_hz)
    run = run_control(plant, Fixed(DUTIES), len(DUTIES))
    ref = hopper.simulate(PARAMS, hops=len(DUTIES), control=DUTIES, control_variable="duty")
    assert run.status == "ok"
    np.testing.assert_allclose(run.hops["control"], DUTIES)
    np.testing.assert_allclose(run.hops["apex_time_s"] - plant.period_s, ref.hops["apex_time_s"], atol=1e-4)


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_read_log_reads_a_log_without_hops(tmp_path: Path, suffix: str) -> None:
    """A drop test's log has no hops file (`hopper identify --make-log --experiment drop`)."""
    from hopper.identify import record_log, write_log

    path = write_log(record_log(PARAMS, "drop", duration_s=0.5, height_m=0.1), tmp_path / f"drop{suffix}")
    samples, hops, _ = read_log(path)
    assert hops == {} and samples["t_s"].size == 251


def test_in_duty_mode_the_sim_plant_log_shows_each_pwm_edge_at_its_time(tmp_path: Path) -> None:
    """At duty 0.5 the commanded valve toggles every 10 ms from the supply's command (50 Hz PWM,
    on-time first) until the exhaust command: the log has a sample at each of those changes, at
    the simulator's times (one sample later than simulate's clock: the plant rests one tick)."""
    with RunLog(tmp_path / "run.parquet", source="sim") as log:
        run_control(SimPlant(PARAMS, control_variable="duty"), Fixed([0.5] * 4), 4, log=log)
    samples = read_log(tmp_path / "run.parquet")[0]
    t, valve = samples["t_s"], samples["valve"]
    changed = np.r_[False, np.diff(valve) != 0]
    ref = hopper.simulate(PARAMS, hops=4, control=[0.5] * 4, control_variable="duty")
    expected: list[float] = []
    for t0, t1 in zip(ref.hops["pressurise_time_s"], ref.hops["exhaust_time_s"], strict=True):
        edges = t0 + 0.01 * np.arange(0, int((t1 - t0) / 0.01) + 1)
        expected += list(edges[edges < t1])
        if len(edges[edges < t1]) % 2 == 1:  # the exhaust comes in an on-phase: a change
            expected.append(t1)
    expected_log = np.array(expected) + 0.002
    np.testing.assert_allclose(t[changed], expected_log[expected_log < t[-1]], atol=1e-4)
    assert len(expected) > 4 * 6


def test_at_a_slow_telemetry_rate_the_virtual_device_gives_each_hop_its_control() -> None:
    """With its 100 ms tick the device would reach the touchdown of a low hop before the next
    tick: it waits at the apex for the command (hold_ms), and every hop flies as commanded."""
    dev = ThreadDevice()
    plant = SerialPlant(
        dev.path, DeviceConfig(telemetry_rate_hz=10, watchdog_ms=LENIENT.watchdog_ms, control_variable="duty")
    )
    try:
        run = run_control(plant, Fixed(DUTIES), len(DUTIES))
    finally:
        dev.close()
    assert run.status == "ok", run.status
    np.testing.assert_allclose(run.hops["control"], DUTIES)


def to_apex(robot: SimulatedRobot, t_s: float) -> tuple[float, dict[str, Any]]:
    """Steps the device clock from `t_s` by 2 ms until an apex: (the clock, the hop record). The
    stops at valve commands on the way are checked: each is the commanded valve at its time."""
    while True:
        record = robot.advance(t_s)
        if record is None:
            t_s += 0.002
        elif "command" in record:
            assert record["command"] == robot.valve and record["time_s"] <= t_s
        else:
            return t_s, record


def test_the_simulated_robot_flies_on_from_an_apex_and_takes_a_control_until_its_touchdown() -> None:
    robot = SimulatedRobot(PARAMS)
    assert robot.begin(0.13) == 0.13
    with pytest.raises(RuntimeError, match="hopping"):
        robot.begin(0.13)
    t_s, record = to_apex(robot, 0.002)
    apex_body_m = record["apex_body_height_m"]
    assert robot.hopping and t_s > record["apex_time_s"]
    assert math.isnan(record["touchdown_time_s"]), "the hop from rest began on the ground"
    # 50 ms after the apex the body has fallen freely (leg and body locked together), not waited.
    fall_s = 0.05
    robot.advance(record["apex_time_s"] + fall_s)
    expected = apex_body_m - 0.5 * PARAMS.gravity_m_s2 * fall_s**2
    assert abs(float(robot._sim.state[2]) - expected) < 1e-6
    lo, hi = robot.limits
    assert robot.set_control(0.2) == hi  # clamped, for the hop in progress
    while not robot.ground_contact:
        t_s += 0.002
        assert robot.advance(t_s) is None
    assert robot.set_control(0.125) is None  # too late: the touchdown has passed
    t_s, record = to_apex(robot, t_s)
    assert record["control"] == hi
    robot.vent()
    with pytest.raises(RuntimeError, match="no hop in progress"):
        robot.set_control(0.13)


def test_simulator_set_control_checks_its_call_and_its_value() -> None:
    sim = hopper.Simulator(PARAMS, control_variable="duty")
    with pytest.raises(RuntimeError, match="begin_hop"):
        sim.set_control(0.5)
    sim.begin_hop(0.5)
    assert sim.set_control(0.7) is None  # the hop from rest began on the ground
    sim.finish_hop()
    sim.begin_hop(0.5)
    with pytest.raises(hopper.ParameterError, match="control"):
        sim.set_control(math.nan)
    assert sim.set_control(2.0) == PARAMS.duty_cycle_max
    assert sim.finish_hop()["control"] == PARAMS.duty_cycle_max


def test_without_a_hold_a_command_in_the_descent_applies_and_a_late_one_waits_for_the_next_apex() -> None:
    """The reference firmware's hop cycle (docs/protocol.md, "Hop cycle"): the device flies on
    from each apex with the last control and takes the answer to its report until the touchdown."""
    dev = ThreadDevice(hold_ms=0.0, watchdog_ms=LENIENT.watchdog_ms, speed=1.0)
    samples: list[Any] = []
    driver = DeviceDriver(dev.path, LENIENT, on_telemetry=samples.append)
    try:
        driver.connect()
        driver.command(0, 0.13, 0.2)
        first = driver.wait_hop(0)
        # A hop from rest starts on the ground: no touchdown (as the firmware reports it); the
        # set-point comes back as sent.
        assert math.isnan(first["touchdown_time_s"]) and first["setpoint_m"] == 0.2
        driver.command(1, 0.125, 0.2)  # at once: during the descent of hop 1
        assert driver.wait_hop(1)["control"] == pytest.approx(0.125)
        # A host that answers after the touchdown (telemetry shows hop 2 on the ground) and
        # before the apex (about 0.3 s later on this real-time clock):
        samples.clear()
        deadline = time.monotonic() + 5.0
        while not any(x.hop_index == 2 and x.flags & m.FLAG_GROUND for x in samples):
            assert time.monotonic() < deadline, "no touchdown of hop 2 in the telemetry"
            driver.poll(0.002)
        driver.command(2, 0.14, 0.2)
        late = driver.wait_hop(2)
        assert late["control"] == pytest.approx(0.125), "hop 2 flew with the last control"
        assert driver.wait_hop(3)["control"] == pytest.approx(0.14), "the late command is the next hop's"
    finally:
        driver.stop()
        dev.close()


def test_duty_cycle_control_on_the_virtual_device_matches_the_simulator(device: Device) -> None:
    """The PWM duty as the control, pressurised at a stroke (its PWM edges fall on round times)."""
    options = {"kp": 3.0, "ki": 2.0, "initial": 0.8}
    config = DeviceConfig(watchdog_ms=LENIENT.watchdog_ms, control_variable="duty")
    law = make_controller("pid", PARAMS, 0.08, "duty", options)
    serial_run = run_control(SerialPlant(device.path, config), law, 6)
    sim_run = run_control(
        SimPlant(PARAMS, control_variable="duty"), make_controller("pid", PARAMS, 0.08, "duty", options), 6
    )
    assert serial_run.status == "ok" == sim_run.status
    np.testing.assert_allclose(serial_run.hops["control"], sim_run.hops["control"], atol=1e-5)
    diff = np.abs(serial_run.hops["measured_apex_m"] - sim_run.hops["measured_apex_m"])
    assert diff.max() < 0.25 * IR_NOISE_M, diff


def test_the_log_records_the_commanded_valve_a_delay_before_the_valve(tmp_path: Path) -> None:
    """Log format v1: the valve column is the command (the device's output pin), which the valve
    follows `valve_delay_s` later. Under stroke timing the supply is commanded when the stroke
    reaches the hop's control, so at the logged rising edge the stroke is at the control (the
    valve itself opens 12 ms later, when the leg has moved on by centimetres)."""
    from hopper.hil import RunLog, read_log

    path = tmp_path / "run.csv"
    with RunLog(path, source="sim") as log:
        run = run_control(SimPlant(PARAMS), make_controller("pd", PARAMS, 0.2), 4, log=log)
    telemetry, _, _ = read_log(path)
    valve, stroke = telemetry["valve"], telemetry["stroke_m"]
    rises = np.flatnonzero((valve[1:] == 1) & (valve[:-1] != 1)) + 1
    # The log opens at t = 0 with the robot at rest before any command (as a device logs from
    # boot, so that a replay sees when the first command came); the first hop starts from rest
    # with the leg below its control: supplied from the next sample on.
    assert telemetry["t_s"][0] == 0.0 and valve[0] == 2 and rises[0] == 1 and rises.size == 4
    # A sample every 2 ms at up to ~1.5 m/s of stroke rate: within 4 mm of the commanded stroke.
    np.testing.assert_allclose(stroke[rises[1:]], run.hops["control"][1:], atol=4e-3)


def test_live_apex_plot_redraws_after_every_hop(tmp_path: Path) -> None:
    from hopper.hil.live import LiveApexPlot

    png = tmp_path / "live.png"
    live = LiveApexPlot(png)
    seen: list[bytes] = []

    def on_hop(record: dict) -> None:
        png.unlink(missing_ok=True)  # so that a file after the call was written by this call
        live(record)
        seen.append(png.read_bytes() if png.exists() else b"")

    run_control(SimPlant(PARAMS), make_controller("pd", PARAMS, 0.2), 4, on_hop=on_hop)
    live.close()
    # Written after every hop, a PNG each time, and redrawn: each hop's image differs from the last
    # (one more point on the plot), not the first one saved again.
    assert len(seen) == 4 and all(image.startswith(b"\x89PNG\r\n\x1a\n") for image in seen)
    assert len(set(seen)) == 4
    assert len(live.heights) == 4 and live.setpoints == [0.2] * 4


def test_a_live_window_without_a_display_is_a_clear_error(capsys: pytest.CaptureFixture[str]) -> None:
    import matplotlib

    from hopper.cli import main

    matplotlib.use("Agg")  # what a headless machine has

    assert main(["control", "--plant", "sim", "--hops", "2", "--live"]) == 2
    assert "no display" in capsys.readouterr().err


def test_a_device_reboot_with_the_port_open_is_armed_again_and_the_clock_goes_on(
    thread_device: ThreadDevice, tmp_path: Path
) -> None:
    def reset(hop: dict[str, object]) -> None:
        if hop["index"] == 2:
            thread_device.reboot()  # the device boots disarmed, its clock and seq at 0

    plant = SerialPlant(thread_device.path, LENIENT)
    with RunLog(tmp_path / "run.csv", source="serial") as log:
        run = run_control(plant, pd(), 6, log=log, on_hop=reset)
    assert run.status == "ok" and run.n_hops == 6
    np.testing.assert_array_equal(run.hops["index"], np.arange(6))
    assert run.stats["device_resets"] == 1 and run.stats["reconnects"] == 0
    assert run.stats["seq_gaps"] == 0 and run.stats["faults"] == []
    samples, hops, _ = read_log(tmp_path / "run.csv")
    assert_continuous_clock(samples["t_s"])
    # The hop times are on the telemetry's clock: the last apex at most one tick after the last
    # sample (the host stops at the last hop report, which goes out before its tick's sample).
    assert np.all(np.diff(hops["apex_time_s"]) > 0) and hops["apex_time_s"][-1] <= samples["t_s"][-1] + 0.002
    assert thread_device.device.stats.hops >= 3  # the rebooted device ran the last hops


def test_a_command_refused_by_a_rebooted_device_arms_it_again(thread_device: ThreadDevice) -> None:
    """The rebooted device's first word is the refusal of a command sent while it was down."""
    driver = DeviceDriver(thread_device.path, LENIENT)
    driver.connect()
    driver.command(0, 0.13, 0.2)
    driver.wait_hop(0)
    thread_device.halt()
    driver.command(1, 0.13, 0.2)  # waits in the pty for the device that boots next
    thread_device.boot()
    hop = driver.wait_hop(1, timeout_s=60.0)
    assert hop["index"] == 1 and hop["measured_apex_m"] > 0.1
    assert (m.COMMAND, m.STATUS_NOT_ARMED) in driver.events.refused
    assert driver.events.device_resets == 1 and driver.stats.seq_gaps == 0
    driver.stop()


class LosesHopReport(VirtualDevice):
    """Loses the hop report of hop 3 once, as a corrupted frame would be (a sequence gap)."""

    lost = False

    def send(self, kind: int, *, droppable: bool = False, **fields: int) -> None:
        if kind == m.HOP and fields["hop_index"] == 3 and not self.lost:
            self.lost = True
            self._seq = (self._seq + 1) & 0xFFFF
            return
        super().send(kind, droppable=droppable, **fields)


@pytest.mark.parametrize("rate_hz", [500, 0], ids=["telemetry shows the next hop", "the next report"])
def test_a_lost_hop_report_is_skipped_and_the_loop_goes_on(rate_hz: int) -> None:
    """The device repeats the last control when no command comes: the host sees it in a later
    hop (from telemetry, or with telemetry off from that hop's report) and goes on from there."""
    # It flies on after 1.5 s without a command: long for a loaded host to be late by, at any hop.
    dev = ThreadDevice(LosesHopReport, hold_ms=1500.0)
    try:
        config = DeviceConfig(telemetry_rate_hz=rate_hz, watchdog_ms=1000)
        plant = SerialPlant(dev.path, config, hop_timeout_s=60.0)
        run = run_control(plant, pd(), 8)
    finally:
        dev.close()
    assert run.status == "ok", run.status
    np.testing.assert_array_equal(run.hops["index"], [0, 1, 2, 4, 5, 6, 7])
    assert run.stats["hops_skipped"] == 1 and run.stats["frames_lost"] == 1
    # Hop 4 repeated hop 3's control (the device's), and the loop commanded hop 5 from it.
    assert np.all(run.hops["measured_apex_m"] > 0.1) and np.all(np.isfinite(run.hops["control"]))
    assert dev.device.stats.hops == 8


def test_a_slow_controller_keeps_the_link_alive() -> None:
    """The controller takes three watchdog times for one hop: the link is serviced meanwhile (the
    device pauses its clock after the apex for the command, rather than repeating the last one)."""
    dev = ThreadDevice(watchdog_ms=500)
    inner = pd()

    class Slow:
        def setpoint(self, index: int) -> float:
            return 0.2

        def control(self, index: int, last: dict[str, Any] | None) -> float:
            if index == 2:
                time.sleep(1.5)  # a slow computation, not a wait for the device
            return float(inner.control(index, last))  # type: ignore[attr-defined]

    try:
        run = run_control(SerialPlant(dev.path, DeviceConfig(watchdog_ms=500)), Slow(), 5)
    finally:
        dev.close()
    assert run.status == "ok" and run.n_hops == 5
    assert run.stats["faults"] == [] and dev.device.stats.faults == []


def test_a_device_fault_ends_the_run_at_once_with_its_code() -> None:
    dev = ThreadDevice()  # waits at the apex for hop 2's command
    plant = SerialPlant(dev.path, hop_timeout_s=120.0)  # a timeout would say "device lost"
    inner = pd()

    class GoesSilent:
        def control(self, index: int, last: dict[str, Any] | None) -> float:
            if index == 2:
                plant.driver.heartbeats_enabled = False  # the host stops feeding the watchdog
                time.sleep(0.6)
            return float(inner.control(index, last))  # type: ignore[attr-defined]

    try:
        run = run_control(plant, GoesSilent(), 10)
    finally:
        dev.close()
    assert run.status.startswith("fault: device fault 1 (watchdog)"), run.status
    assert run.n_hops == 2 and [f["code"] for f in run.stats["faults"]] == [m.FAULT_WATCHDOG]
    assert not plant.driver.link.is_open


def test_a_refused_command_is_an_error_not_a_timeout(thread_device: ThreadDevice) -> None:
    driver = DeviceDriver(thread_device.path, LENIENT)
    driver.connect()
    assert driver._request(m.DISARM) == m.STATUS_OK
    driver.command(0, 0.13, 0.2)
    with pytest.raises(CommandRefused, match="hop 0: not armed") as err:
        driver.wait_hop(0, timeout_s=120.0)
    assert err.value.status == m.STATUS_NOT_ARMED
    assert driver.events.device_resets == 0  # the host disarmed it: not a reboot
    driver.stop()


def test_an_armed_idle_link_is_fed_at_the_watchdog_the_device_applies(thread_device: ThreadDevice) -> None:
    """9000 ms is clamped to the protocol's 2000 ms: the heartbeats come every 500 ms, not 2.25 s."""
    driver = DeviceDriver(thread_device.path, DeviceConfig(watchdog_ms=9000))
    assert driver.heartbeat_s == pytest.approx(0.5)
    driver.connect()
    assert thread_device.device.config["watchdog_ms"] == 2000
    end = time.monotonic() + 2.5  # past 2.25 s, the heartbeat period of the requested watchdog
    while time.monotonic() < end:
        driver.poll(0.01)
    assert driver.events.faults == [] and thread_device.device.fault is None
    driver.stop()


def test_a_non_finite_control_is_refused_on_the_host(thread_device: ThreadDevice) -> None:
    class NanAfterTwo:
        def control(self, index: int, last: dict[str, Any] | None) -> float:
            return 0.13 if index < 2 else math.nan

    driver = DeviceDriver(thread_device.path)
    for bad in (math.nan, math.inf):
        with pytest.raises(hopper.ParameterError, match="finite") as err:
            driver.command(0, bad)
        assert err.value.name == "control"
    serial_run = run_control(SerialPlant(thread_device.path, LENIENT), NanAfterTwo(), 4)
    sim_run = run_control(SimPlant(PARAMS), NanAfterTwo(), 4)
    for run in (serial_run, sim_run):
        assert run.status.startswith("error: ") and "control" in run.status and run.n_hops == 2
    assert serial_run.stats["clamped_commands"] == 0  # never sent as MISSING and clamped
    assert thread_device.device.stats.hops == 2


def test_device_times_wrap_at_2_to_the_32_and_never_read_as_missing() -> None:
    assert m.time_us(2**32 * 1e-6) == 0
    assert m.time_us(4294.967294) == 2**32 - 2
    assert m.time_us(4294.967295) == 2**32 - 2  # MISSING means unknown: moved by 1 us
    assert m.time_us(4294.967296 + 0.5) == 500_000 and m.time_us(math.nan) == m.MISSING_U32
    # The host unwraps a device clock across its wrap without a step.
    samples: list[Any] = []
    driver = DeviceDriver("loop://", on_telemetry=samples.append)
    driver.link.open()
    times = 4294.960 + 0.002 * np.arange(8)
    for k, t in enumerate(times):
        fields = {"stroke_um": 0, "body_height_um": 0, "valve": 2, "flags": 0, "hop_index": 0}
        driver.link.send_raw(m.frame(m.TELEMETRY, k, t_us=m.time_us(t), **fields))
    deadline = time.monotonic() + 10.0
    while len(samples) < times.size and time.monotonic() < deadline:
        driver.poll(0.01)
    np.testing.assert_allclose([s.t_s for s in samples], times, atol=1e-9)
    driver.stop()


def test_ctrl_c_in_the_loop_stops_the_device_and_keeps_the_hops(thread_device: ThreadDevice) -> None:
    def interrupt(hop: dict[str, object]) -> None:
        if hop["index"] == 2:
            raise KeyboardInterrupt

    plant = SerialPlant(thread_device.path, LENIENT)
    with pytest.raises(hopper.InterruptedRun) as err:
        run_control(plant, pd(), 10, on_hop=interrupt)
    run = err.value.result
    assert run.status == "interrupted" and run.n_hops == 3  # type: ignore[attr-defined]
    assert not plant.driver.link.is_open
    deadline = time.monotonic() + 10.0
    while thread_device.device.armed and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not thread_device.device.armed  # disarmed: valve to exhaust


def test_ctrl_c_on_hopper_control_prints_the_summary(device: Device, tmp_path: Path) -> None:
    log = tmp_path / "run.csv"
    cmd = [sys.executable, "-m", "hopper.cli", "control", "--plant", device.path, "--hops", "500"]
    cmd += LENIENT_CLI
    hops_file = tmp_path / "run.hops.csv"

    def three_hops_logged(proc: subprocess.Popen[str]) -> None:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and proc.poll() is None:
            if hops_file.exists() and len(hops_file.read_text().splitlines()) > 3:  # a header, 3 hops
                break
            time.sleep(0.05)

    child = interrupt(cmd + ["--json", "--log", str(log)], three_hops_logged, timeout_s=60)
    out, err = child.out, child.err
    assert child.returncode == 130, err
    assert "Traceback" not in err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["status"] == "interrupted" and summary["hops"] >= 3
    samples, hops, _ = read_log(log)
    assert hops["index"].size == summary["hops"] and samples["t_s"].size == summary["samples"]


@pytest.mark.parametrize(
    ("call", "name"),
    [
        # A NaN timeout would wait for ever, a rate without bound never finish a hop.
        (lambda: DeviceDriver("loop://", timeout_s=math.nan), "timeout_s"),
        (lambda: DeviceDriver("loop://", reconnect_timeout_s=-1.0), "reconnect_timeout_s"),
        (lambda: DeviceDriver("loop://", heartbeat_s=0.0), "heartbeat_s"),
        (lambda: DeviceDriver("loop://", config={"watchdog_ms": 100}), "config"),
        (lambda: Link(None), "url"),  # type: ignore[arg-type]
        (lambda: Link("loop://", read_timeout_s=math.nan), "read_timeout_s"),
        (lambda: Link("loop://", baudrate=-1), "baudrate"),
        (lambda: SimPlant(PARAMS, rate_hz=1e300), "rate_hz"),
        (lambda: SimPlant(PARAMS, rate_hz=math.nan), "rate_hz"),
        (lambda: SimPlant(PARAMS, sensors="x"), "sensors"),  # type: ignore[arg-type]
        (lambda: SimulatedRobot("params"), "params"),  # type: ignore[arg-type]
        (lambda: register_controller("pd", 5), "factory"),  # type: ignore[arg-type]
        (lambda: make_controller(None, PARAMS, 0.2), "controller"),  # type: ignore[arg-type]
        (lambda: run_control(SimPlant(PARAMS), make_controller("pd", PARAMS, 0.2), "x"), "hops"),  # type: ignore[arg-type]
        (lambda: run_control(None, make_controller("pd", PARAMS, 0.2), 2), "plant"),  # type: ignore[arg-type]
        (lambda: run_control(SimPlant(PARAMS), None, 2), "controller"),
    ],
)
def test_bad_hil_arguments_are_parameter_errors_naming_them(call, name: str) -> None:
    with pytest.raises(hopper.ParameterError, match=name) as caught:
        call()
    assert caught.value.name == name
    assert make_controller("pd", PARAMS, 0.2) is not None  # the registry is unchanged


def test_the_simulated_robot_rejects_a_bad_sample_interval() -> None:
    robot = SimulatedRobot(PARAMS)
    robot.begin(0.13)
    for dt in (math.nan, 0.0, -1.0, math.inf):
        with pytest.raises(hopper.ParameterError, match="dt_s"):
            robot.measure(dt)
    stroke, body = robot.measure(0.002)
    assert math.isfinite(stroke) and math.isfinite(body)


@pytest.fixture
def pty_master() -> Iterator[int]:
    master, slave, _ = open_pty()
    try:
        yield master
    finally:
        os.close(master)
        os.close(slave)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"speed": 1e-300}, "speed"),
        ({"speed": 1e300}, "speed"),
        ({"speed": -1.0}, "speed"),
        ({"speed": math.nan}, "speed"),
        ({"speed": "x"}, "speed"),
        ({"hold_ms": math.nan}, "hold_ms"),
        ({"hold_ms": math.inf}, "hold_ms"),
        ({"hold_ms": -1.0}, "hold_ms"),
        ({"rate_hz": "x"}, "rate_hz"),
        ({"rate_hz": None}, "rate_hz"),
        ({"rate_hz": math.nan}, "rate_hz"),
        ({"rate_hz": -1}, "rate_hz"),
        ({"rate_hz": 1.5}, "rate_hz"),
        ({"watchdog_ms": "x"}, "watchdog_ms"),
        ({"watchdog_ms": None}, "watchdog_ms"),
        ({"watchdog_ms": math.nan}, "watchdog_ms"),
        ({"watchdog_ms": -1}, "watchdog_ms"),
        ({"watchdog_ms": 1.5}, "watchdog_ms"),
        ({"device_id": "x"}, "device_id"),
        ({"device_id": -1}, "device_id"),
        ({"device_id": 2**40}, "device_id"),
        ({"device_id": math.nan}, "device_id"),
        ({"log": "x"}, "log"),
        ({"robot": "x"}, "robot"),
        ({"fd": -1}, "fd"),
        ({"fd": "x"}, "fd"),
        ({"fd": None}, "fd"),
    ],
)
def test_bad_virtual_device_arguments_are_parameter_errors(pty_master: int, kwargs: dict, name: str) -> None:
    args: dict[str, Any] = {"fd": pty_master, "robot": make_robot(PARAMS, "stroke", 0), **kwargs}
    with pytest.raises(hopper.ParameterError, match=name) as caught:
        VirtualDevice(args.pop("fd"), args.pop("robot"), **args)
    assert caught.value.name == name


def test_the_virtual_device_keeps_clamping_valid_integers(pty_master: int) -> None:
    device = VirtualDevice(
        pty_master, make_robot(PARAMS, "stroke", 0), rate_hz=100_000, watchdog_ms=0, device_id=2**32 - 1
    )
    assert device.config["telemetry_rate_hz"] == m.MAX_TELEMETRY_HZ
    assert device.config["watchdog_ms"] == m.WATCHDOG_MIN_MS
    for speed in (VirtualDevice.MIN_SPEED, VirtualDevice.MAX_SPEED):
        VirtualDevice(pty_master, make_robot(PARAMS, "stroke", 0), speed=speed)


@pytest.mark.parametrize("duration", [math.nan, math.inf, -1.0, "x", [1, 2]])
def test_a_bad_device_duration_is_a_parameter_error(pty_master: int, duration: Any) -> None:
    device = VirtualDevice(pty_master, make_robot(PARAMS, "stroke", 0), speed=1000.0)
    with pytest.raises(hopper.ParameterError, match="duration_s") as caught:
        device.run(duration_s=duration)
    assert caught.value.name == "duration_s"
    assert device.run(duration_s=0.01).telemetry > 0  # a good one still runs


@pytest.mark.parametrize("seed", [1.5, math.nan, None, "x", 2**64, -(2**63) - 1])
def test_make_robot_checks_its_seed(seed: Any) -> None:
    with pytest.raises(hopper.ParameterError, match="seed") as caught:
        make_robot(PARAMS, "stroke", seed)
    assert caught.value.name == "seed"


def test_make_robot_takes_the_seeds_simulate_takes() -> None:
    # An integer in [-2^63, 2^64), taken modulo 2^64, as hopper.simulate.
    assert make_robot(PARAMS, "stroke", -1).seed == 2**64 - 1
    assert make_robot(PARAMS, "stroke", -(2**63)).seed == 2**63
    assert make_robot(PARAMS, "stroke", np.int64(3)).seed == 3


@pytest.mark.parametrize("link", [5, b"/tmp/link", 1.5])
def test_open_pty_rejects_a_bad_link(link: Any) -> None:
    with pytest.raises(hopper.ParameterError, match="link") as caught:
        open_pty(link)
    assert caught.value.name == "link"


def test_the_hil_cli_reports_an_out_of_range_speed_without_a_traceback() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "hopper.cli", "hil", "--pty", "--duration-s", "0.2", "--speed", "1e-300"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert "argument --speed" in proc.stderr and "Traceback" not in proc.stderr
    assert proc.stdout == ""  # refused by argparse, before a pty is opened and printed


def test_the_sim_plant_takes_the_seeds_simulate_takes() -> None:
    # -1 and 2^64 - 1 are one seed, as in hopper.simulate (the robot's noise generator too).
    a, b = SimulatedRobot(PARAMS, seed=-1), SimulatedRobot(PARAMS, seed=2**64 - 1)
    for robot in (a, b):
        robot.begin(0.13)
        robot.advance(0.01)
    assert a.measure(0.002) == b.measure(0.002)
    assert SimPlant(PARAMS, seed=-1).robot.seed == 2**64 - 1


@pytest.mark.parametrize(("pending", "expected"), [(3, 6), (5, 6), (6, 6), (9, 9)], ids=str)
def test_at_an_apex_a_stale_command_takes_the_next_index(
    pty_master: int, pending: int, expected: int
) -> None:
    """As the firmware's begin_hop: a pending command for the hop just flown (5) or an earlier one
    (3) goes to the next hop as hop 6; hop indices never repeat or go back. One for a later hop
    keeps its index."""
    robot = make_robot(PARAMS, "stroke", 0)
    device = VirtualDevice(pty_master, robot, hold_ms=0.0)
    robot.begin(0.13)
    t_s, record = to_apex(robot, 0.002)  # stopped at the first apex, the next hop begun
    device.armed, device.hop_index = True, 5
    device._current = {"hop_index": 5, "control": 130000, "setpoint_um": 200000}
    device._pending = {"hop_index": pending, "control": 125000, "setpoint_um": 200000}
    device._next_hop()
    assert device.hop_index == expected and device._pending is None
    t_s, record = to_apex(robot, t_s)
    assert record["control"] == pytest.approx(0.125)


def test_a_50_ms_watchdog_holds_through_the_wait_at_each_apex() -> None:
    # The device waited at the apex before sending the sample the host reads through before it
    # answers: both waited 50 ms, the host without a heartbeat, and a 50 ms watchdog tripped.
    dev = ThreadDevice(hold_ms=50.0, speed=4.0)
    plant = SerialPlant(dev.path, DeviceConfig(watchdog_ms=50))
    try:
        run = run_control(plant, pd(), 6)
    finally:
        dev.close()
    assert run.status == "ok", run.status
    assert run.n_hops == 6


def _control(*args: str) -> subprocess.CompletedProcess[str]:
    command = [sys.executable, "-m", "hopper.cli", "control", "--hops", "2", *args]
    return subprocess.run(command, capture_output=True, text=True, timeout=60)


def test_a_port_that_cannot_be_used_still_gives_the_summary(tmp_path: Path) -> None:
    regular = tmp_path / "regular.txt"
    regular.write_text("not a port\n")
    out = _control("--plant", str(regular), "--log", str(tmp_path / "r.csv"))
    assert out.returncode != 0
    assert "status: device lost: cannot use" in out.stdout and "not a serial port?" in out.stdout, out.stdout


@pytest.mark.parametrize("rate", ["0.5", "5", "10.5"])
def test_a_serial_plant_takes_whole_telemetry_rates_a_device_applies(rate: str, tmp_path: Path) -> None:
    # 0.5 went out as 0 (telemetry off), 5 came back as 10 Hz.
    out = _control("--plant", str(tmp_path / "none"), "--rate-hz", rate)
    assert out.returncode == 2
    assert "--rate-hz: a device takes a whole number of Hz in [10, 1000]" in out.stderr


def test_a_second_host_on_a_port_in_use_is_refused() -> None:
    dev = ThreadDevice()
    first = SerialPlant(dev.path, LENIENT)
    try:
        first.driver.connect()
        second = SerialPlant(dev.path, LENIENT)
        with pytest.raises(LinkError, match="cannot use"):
            second.driver.connect()
        assert first.driver.link.stats.reconnects == 0
    finally:
        first.driver.stop()
        dev.close()


def test_hellos_to_a_silent_port_are_paced() -> None:
    driver = DeviceDriver("loop://", LENIENT, connect_timeout_s=0.3)
    with pytest.raises(LinkError, match="no hello"):
        driver.connect()
    # loop:// answers at once (with the host's own frames): 13,000 hellos a second before.
    assert driver.link.stats.tx_frames <= 0.3 / 0.05 + 2


def test_a_device_of_another_protocol_version_is_refused_by_name() -> None:
    master, slave, path = open_pty()
    fields = {"protocol_version": 2, "role": m.ROLE_DEVICE, "software_major": 2, "software_minor": 0}
    payload = hopper._core.encode_message(m.HELLO, {**fields, "device_id": 7})
    hello = hopper._core.encode_frame(m.HELLO, 0, payload)
    stop = threading.Event()

    def device() -> None:
        while not stop.is_set():
            os.write(master, hello)
            time.sleep(0.02)

    writer = threading.Thread(target=device, daemon=True)
    writer.start()
    try:
        driver = DeviceDriver(path, LENIENT, connect_timeout_s=1.0)
        with pytest.raises(LinkError, match="speaks protocol version 2; this host speaks version 1"):
            driver.connect()
    finally:
        stop.set()
        writer.join()
        os.close(master)
        os.close(slave)


def test_csv_and_parquet_logs_read_back_with_the_same_column_types(tmp_path: Path) -> None:
    kinds = []
    for name in ("run.csv", "run.parquet"):
        with RunLog(tmp_path / name, source="sim") as log:
            run_control(SimPlant(PARAMS), pd(), 3, log=log)
        samples, hops, _ = read_log(tmp_path / name)
        kinds.append(({k: v.dtype for k, v in samples.items()}, {k: v.dtype for k, v in hops.items()}))
    assert kinds[0] == kinds[1]
    assert kinds[0][0]["valve"] == np.int8 and kinds[0][1]["index"] == np.int32
