"""Hardware in the loop over a real pseudo-terminal: the virtual device in a subprocess, the host
driver and control loop against it, compared with the simulator directly; link faults."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

import hopper
from hopper.hil import (
    DeviceDriver,
    Link,
    RunLog,
    SerialPlant,
    SimPlant,
    make_controller,
    read_log,
    run_control,
)
from hopper.hil import messages as m
from hopper.hil.driver import DeviceConfig

SPEED = 5.0
PARAMS = hopper.Params.default()
IR_NOISE_M = 0.002


class Device:
    """A `hopper hil --pty` subprocess; `path` is the port it printed first."""

    def __init__(self, *args: str) -> None:
        cmd = [sys.executable, "-m", "hopper.cli", "hil", "--pty", "--speed", str(SPEED), "--json", *args]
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


def pd(setpoint: float = 0.2) -> object:
    return make_controller("pd", PARAMS, setpoint)


def test_closed_loop_on_the_virtual_device_matches_the_simulator(device: Device, tmp_path: Path) -> None:
    log_path = tmp_path / "run.parquet"
    with RunLog(log_path, source="serial") as log:
        serial_run = run_control(SerialPlant(device.path), pd(), 20, log=log)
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
    np.testing.assert_allclose(np.diff(samples["t_s"]), 0.002, atol=1e-6)
    assert set(np.unique(samples["valve"])) <= {0, 1, 2} and 1 in samples["valve"]
    np.testing.assert_array_equal(hops["index"], np.arange(20))
    np.testing.assert_allclose(hops["measured_apex_m"], serial_run.hops["measured_apex_m"])
    summary = device.summary()
    assert summary["rx_rejected"] == 0 and summary["tx_dropped"] == 0 and summary["faults"] == []


def test_garbled_truncated_and_random_bytes_are_rejected_and_the_link_survives(device: Device) -> None:
    driver = DeviceDriver(device.path)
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
    received = []
    deadline = time.monotonic() + 1.0
    while len(received) < 3 and time.monotonic() < deadline:
        received += link.receive(0.05)
    assert [(r.kind, r.seq) for r in received] == [(m.ACK, 7), (m.ACK, 9), (m.TELEMETRY, 10)]
    assert link.stats.rx_rejected == 2 and link.stats.seq_gaps == 1 and link.stats.frames_lost == 1
    link.close()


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
    # ms of silence when it tripped: the watchdog time plus a tick (and a loaded machine's scheduling)
    assert 200 <= fault["detail"] < 300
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
    config = DeviceConfig(telemetry_rate_hz=5000, watchdog_ms=10, limits=(0.0, 1.0))
    driver = DeviceDriver(device.path, config)
    driver.connect()
    driver.command(0, 0.5, 0.2)  # far beyond the stroke range
    hop = driver.wait_hop(0)
    assert hop["control"] == pytest.approx(PARAMS.control_stroke_max_m)
    assert driver.events.clamped_commands == 1
    driver.stop()


def test_a_device_that_disappears_ends_the_run_cleanly_with_the_log_kept(
    device: Device, tmp_path: Path
) -> None:
    log_path = tmp_path / "run.csv"

    def unplug(hop: dict[str, object]) -> None:
        if hop["index"] == 3:
            device.proc.kill()

    plant = SerialPlant(device.path, reconnect_timeout_s=0.3)
    with RunLog(log_path, source="serial") as log:
        run = run_control(plant, pd(), 50, log=log, on_hop=unplug)
    assert run.status.startswith("device lost") and run.n_hops == 4
    samples, hops, _ = read_log(log_path)
    np.testing.assert_array_equal(hops["index"], [0, 1, 2, 3])
    assert samples["t_s"].size == run.samples and samples["t_s"][-1] >= hops["apex_time_s"][-1]
    assert not plant.driver.link.is_open


def test_the_host_reconnects_to_a_restarted_device(tmp_path: Path) -> None:
    link = tmp_path / "hopper-device"
    devices = [Device("--pty-link", str(link))]

    def restart(hop: dict[str, object]) -> None:
        if hop["index"] == 2:
            devices[0].kill()
            devices.append(Device("--pty-link", str(link)))

    try:
        plant = SerialPlant(str(link), reconnect_timeout_s=5.0)
        run = run_control(plant, pd(), 6, on_hop=restart)
        assert run.status == "ok" and run.n_hops == 6
        assert run.stats["reconnects"] == 1
        assert np.all(run.hops["measured_apex_m"] > 0.1)
        assert os.path.realpath(link) == devices[-1].path
    finally:
        for d in devices:
            d.kill()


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
            + ["--plot", str(tmp_path / "apex.png"), "--json"],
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


def test_the_sim_plant_with_a_stepped_law_is_simulate_with_the_builtin_law() -> None:
    from hopper.control import PD, Sensors

    run = run_control(SimPlant(PARAMS), make_controller("pd", PARAMS, 0.2), 12)
    ref = hopper.simulate(PARAMS, hops=12, control=PD(setpoint=0.2), sensors=Sensors(), seed=0)
    np.testing.assert_allclose(run.hops["control"], ref.hops["control"], atol=1e-5)
    np.testing.assert_allclose(run.hops["measured_apex_m"], ref.hops["measured_apex_m"], atol=1e-4)


def test_duty_cycle_control_on_the_virtual_device_matches_the_simulator(device: Device) -> None:
    """The PWM duty as the control, pressurised at a stroke (its PWM edges fall on round times)."""
    options = {"kp": 3.0, "ki": 2.0, "initial": 0.8}
    config = DeviceConfig(control_variable="duty")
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
    # The first hop starts from rest with the leg below its control: supplied from the start.
    assert valve[0] == 1 and rises.size == 3
    # A sample every 2 ms at up to ~1.5 m/s of stroke rate: within 4 mm of the commanded stroke.
    np.testing.assert_allclose(stroke[rises], run.hops["control"][1:], atol=4e-3)


def test_live_apex_plot_redraws_after_every_hop(tmp_path: Path) -> None:
    from hopper.hil.live import LiveApexPlot

    png = tmp_path / "live.png"
    live = LiveApexPlot(png)
    seen: list[int] = []

    def on_hop(record: dict) -> None:
        live(record)
        seen.append(png.stat().st_size if png.exists() else 0)

    run_control(SimPlant(PARAMS), make_controller("pd", PARAMS, 0.2), 4, on_hop=on_hop)
    live.close()
    assert len(seen) == 4 and all(size > 0 for size in seen)
    assert len(live.heights) == 4 and live.setpoints == [0.2] * 4


def test_a_live_window_without_a_display_is_a_clear_error(capsys: pytest.CaptureFixture[str]) -> None:
    import matplotlib

    from hopper.cli import main

    matplotlib.use("Agg")  # what a headless machine has

    assert main(["control", "--plant", "sim", "--hops", "2", "--live"]) == 2
    assert "no display" in capsys.readouterr().err
