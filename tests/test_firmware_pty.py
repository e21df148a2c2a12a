"""The host driver against the firmware's own device code: `firmware/test/pty_device.c` runs
`src/device.c` and `src/protocol.c` on a host pseudo-terminal (built with gcc, ASan and UBSan)
behind a kinematic stand-in robot that flies to a 0.2 m apex whenever the supply pushes it off.
The same driver and control loop as against the virtual device; this checks that the C
firmware and the Python host agree on the protocol, the hop cycle and the safety semantics."""

from __future__ import annotations

import math
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

import hopper
from hopper.hil import DeviceDriver, SerialPlant, make_controller, run_control
from hopper.hil import messages as m
from hopper.hil.driver import DeviceConfig, DeviceFault, Telemetry

FIRMWARE = Path(__file__).resolve().parents[1] / "firmware"
LENIENT = DeviceConfig(watchdog_ms=2000)  # a loaded test machine does not trip it by itself
APEX_M = 0.2  # the stand-in robot's flight apex (FLIGHT_APEX_UM)


@pytest.fixture(scope="module")
def firmware_binary() -> Path:
    subprocess.run(["make", "-s", "-C", str(FIRMWARE), "build/pty_device"], check=True, timeout=300)
    return FIRMWARE / "build" / "pty_device"


@pytest.fixture
def firmware(firmware_binary: Path) -> Iterator[str]:
    proc = subprocess.Popen([str(firmware_binary)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    path = proc.stdout.readline().strip()
    assert path.startswith("/dev/"), proc.communicate(timeout=10)
    yield path
    proc.terminate()
    _, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err  # a sanitizer report fails the test


def test_each_commanded_hop_is_flown_once_with_its_control(firmware: str) -> None:
    driver = DeviceDriver(firmware, LENIENT)
    driver.connect()
    controls = [0.13, 0.14, 0.125, 0.145, 0.12]
    reports = []
    try:
        for index, control in enumerate(controls):
            driver.command(index, control)
            reports.append(driver.wait_hop(index))
    finally:
        driver.stop()
    assert [r["index"] for r in reports] == list(range(len(controls)))
    assert [r["control"] for r in reports] == pytest.approx(controls, abs=1e-6)
    apexes = np.array([r["measured_apex_m"] for r in reports])
    np.testing.assert_allclose(apexes, APEX_M, atol=1e-5)
    assert math.isnan(reports[0]["touchdown_time_s"]), "the first hop starts on the ground"
    for r in reports[1:]:
        assert r["touchdown_time_s"] < r["liftoff_time_s"] < r["apex_time_s"]
    # Each command, sent in answer to the last apex report, reached the robot in the descent and
    # applied to that hop: one flight (0.40 s) and a stance (< 0.2 s) between apexes, never two.
    gaps = np.diff([r["apex_time_s"] for r in reports])
    assert np.all(gaps < 0.6), gaps
    assert driver.events.hops_skipped == 0 and driver.events.clamped_commands == 0


def test_a_command_beyond_the_limits_is_clamped_and_flown(firmware: str) -> None:
    driver = DeviceDriver(firmware, LENIENT)
    driver.connect()
    try:
        driver.command(0, 0.3)
        report = driver.wait_hop(0)
    finally:
        driver.stop()
    assert report["control"] == pytest.approx(0.145, abs=1e-6)  # the device's stroke limit
    assert driver.events.clamped_commands == 1


def test_a_silent_host_trips_the_watchdog_and_the_valve_exhausts(firmware: str) -> None:
    seen: list[Telemetry] = []
    driver = DeviceDriver(firmware, DeviceConfig(watchdog_ms=100), on_telemetry=seen.append)
    driver.connect()
    try:
        driver.command(0, 0.13)
        time.sleep(0.5)  # no heartbeats: the device stops waiting after 100 ms
        with pytest.raises(DeviceFault) as fault:
            driver.wait_hop(0, timeout_s=2.0)
        assert fault.value.code == m.FAULT_WATCHDOG and fault.value.detail >= 100
        driver.poll(0.05)
        assert seen[-1].valve == m.VALVE_EXHAUST and seen[-1].flags & m.FLAG_FAULT
        assert not seen[-1].flags & m.FLAG_ARMED
    finally:
        driver.stop()


def test_a_pd_loop_runs_on_the_firmware(firmware: str) -> None:
    params = hopper.Params.default()
    run = run_control(SerialPlant(firmware, LENIENT), make_controller("pd", params, 0.2), 6)
    assert run.status == "ok" and run.n_hops == 6
    np.testing.assert_allclose(run.hops["measured_apex_m"], APEX_M, atol=1e-5)
    lo, hi = params.control_stroke_min_m, params.control_stroke_max_m
    assert np.all((run.hops["control"] >= lo - 1e-9) & (run.hops["control"] <= hi + 1e-9))
    assert run.samples > 100
