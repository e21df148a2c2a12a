"""The `hopper hil` (virtual device on a pty) and `hopper control` (one control loop) subcommands."""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path
from typing import Any

from .. import _args
from .._loading import load_params
from ..errors import InterruptedRun, ParameterError
from . import messages as m
from .controllers import CONTROLLERS, make_controller

# The device, driver, log and loop modules (pyserial, pyarrow, ptys) load when a command runs.


def _speed(text: str) -> float:
    """A virtual device's clock speed-up, within the bounds it accepts (checked before the pty opens)."""
    from .device import VirtualDevice

    value = _args.positive(text)
    if not VirtualDevice.MIN_SPEED <= value <= VirtualDevice.MAX_SPEED:
        raise argparse.ArgumentTypeError(
            f"must lie in [{VirtualDevice.MIN_SPEED:g}, {VirtualDevice.MAX_SPEED:g}], got {text}"
        )
    return value


def _rate_hz(text: str) -> float:
    """A telemetry rate a device applies: above 0, at most the protocol's 1000 Hz."""
    value = _args.positive(text)
    if value > m.MAX_TELEMETRY_HZ:
        raise argparse.ArgumentTypeError(f"must be at most {m.MAX_TELEMETRY_HZ} Hz, got {text}")
    return value


def _schedule(text: str) -> float | list[tuple[float, float]]:
    """`0.2` or `0:0.15,10:0.2` (from hop 0 at 0.15 m, from hop 10 at 0.2 m)."""
    try:
        if ":" not in text:
            return float(text)
        points = [item.split(":") for item in text.split(",")]
        return [(float(a), float(h)) for a, h in points]
    except ValueError:
        raise ParameterError(f"--setpoint expects 0.2 or 0:0.15,10:0.2, got {text!r}", "setpoint") from None


def cmd_hil(args: argparse.Namespace) -> int:
    from ..control import Sensors
    from .device import VirtualDevice, make_robot, open_pty
    from .log import RunLog

    if not args.pty:
        raise ParameterError("only the pseudo-terminal device exists so far: pass --pty", "pty")
    params = load_params(args.params, args.set)
    robot = make_robot(params, args.control_variable, args.seed, Sensors())
    master, slave, path = open_pty(args.pty_link)
    print(path, flush=True)
    log = RunLog(args.log, source="virtual-device", params_toml=params.to_toml()) if args.log else None
    device = VirtualDevice(
        master,
        robot,
        rate_hz=args.rate_hz,
        watchdog_ms=args.watchdog_ms,
        speed=args.speed,
        hold_ms=args.hold_ms,
        log=log,
    )
    signal.signal(signal.SIGTERM, lambda *_: device.stop())
    try:
        stats = device.run(duration_s=args.duration_s)
    except KeyboardInterrupt:
        stats = device.stats
    finally:
        if log is not None:
            log.close()
        if args.pty_link is not None and Path(args.pty_link).is_symlink():
            Path(args.pty_link).unlink()  # the pty is gone with this process
    summary = {
        "rx_frames": stats.rx_frames,
        "rx_rejected": stats.rx_rejected,
        "rx_refused": stats.rx_refused,
        "tx_frames": stats.tx_frames,
        "tx_dropped": stats.tx_dropped,
        "hops": stats.hops,
        "faults": stats.faults,
    }
    print(
        json.dumps(summary) if args.json else "\n".join(f"{k}: {v}" for k, v in summary.items()), flush=True
    )
    return 0


def cmd_control(args: argparse.Namespace) -> int:
    from .driver import DeviceConfig
    from .log import RunLog
    from .loop import ControlRun, Plant, SerialPlant, SimPlant, plot_apex, run_control

    params = load_params(args.params, args.set)
    options: dict[str, float] = {}
    for name in ("kp", "ki", "kd", "initial"):
        value = getattr(args, name)
        if value is not None:
            options[name] = value
    controller = make_controller(
        args.controller, params, _schedule(args.setpoint), args.control_variable, options
    )
    plant: Plant
    if args.plant == "sim":
        plant = SimPlant(params, control_variable=args.control_variable, seed=args.seed, rate_hz=args.rate_hz)
    else:
        rate = args.rate_hz
        if rate != int(rate) or not m.MIN_TELEMETRY_HZ <= rate <= m.MAX_TELEMETRY_HZ:
            # The protocol carries whole Hz, and a device clamps a rate to its range: 0.5 would
            # have gone out as 0, telemetry off, and 5 come back as 10 Hz.
            raise ParameterError(
                f"--rate-hz: a device takes a whole number of Hz in [{m.MIN_TELEMETRY_HZ}, "
                f"{m.MAX_TELEMETRY_HZ}], got {rate:g}",
                "rate_hz",
            )
        config = DeviceConfig(
            telemetry_rate_hz=int(rate),
            watchdog_ms=args.watchdog_ms,
            control_variable=args.control_variable,
        )
        plant = SerialPlant(
            args.plant,
            config,
            hop_timeout_s=args.hop_timeout_s,
            baudrate=args.baud,
            connect_timeout_s=args.connect_timeout_s,
        )
    log = None
    if args.log:
        source = "sim" if args.plant == "sim" else "serial"
        log = RunLog(args.log, source=source, params_toml=params.to_toml() if args.plant == "sim" else "")
    live = None
    if args.live:
        from .live import LiveApexPlot

        try:
            live = LiveApexPlot(args.plot, window=True, title=f"{args.controller} on {args.plant} (live)")
        except RuntimeError as err:
            raise ValueError(str(err)) from None
    interrupted = False
    try:
        run = run_control(plant, controller, args.hops, log=log, on_hop=live)
    except InterruptedRun as err:  # Ctrl-C: the device was stopped; report the hops so far
        if not isinstance(err.result, ControlRun):
            raise
        run, interrupted = err.result, True
    finally:
        if log is not None:
            log.close()
        if live is not None:
            live.close()
    if args.plot:
        plot_apex(run, args.plot, title=f"{args.controller} on {args.plant}: apex heights")
    summary: dict[str, Any] = {
        "status": run.status,
        "hops": run.n_hops,
        "samples": run.samples,
        "measured_apex_m": [round(float(h), 5) for h in run.hops["measured_apex_m"]],
        "control": [round(float(c), 6) for c in run.hops["control"]],
        "link": {k: v for k, v in run.stats.items() if k != "faults"},
        "faults": run.stats.get("faults", []),
    }
    if args.json:
        print(json.dumps(summary))
    else:
        for i, (h, u) in enumerate(zip(summary["measured_apex_m"], summary["control"], strict=True)):
            print(f"hop {i:3d}  control {u:.5f}  measured apex {h:.4f} m")
        link = f"; link {summary['link']}" if summary["link"] else ""
        print(f"status: {run.status}; {run.samples} telemetry samples{link}")
    if args.plot:
        print(f"plot saved to {args.plot}", file=sys.stderr if args.json else sys.stdout)
    if interrupted:
        return 130  # the shell's code for SIGINT
    return 0 if run.status == "ok" else 1


def add_subcommands(sub: Any) -> None:
    """Registers `hil` and `control` on the `hopper` command's subparsers."""

    def common(p: argparse.ArgumentParser) -> None:
        p.add_argument("--params", default="default", help="preset name or TOML file (default: default)")
        p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="change a parameter")
        p.add_argument("--seed", type=_args.seed, default=0, help="seed of the sensor noise (default 0)")
        p.add_argument("--control-variable", choices=["stroke", "duty"], default="stroke")
        p.add_argument("--json", action="store_true", help="print the summary as JSON")

    hil = sub.add_parser(
        "hil",
        help="a virtual valve controller: the simulator in real time behind the serial protocol",
        epilog="example: hopper hil --pty --speed 1 --log device.csv   (prints the port path first)",
    )
    common(hil)
    hil.add_argument("--pty", action="store_true", help="open a pseudo-terminal (its path is the first line)")
    hil.add_argument("--pty-link", metavar="PATH", help="also make a symlink PATH to the pty (a stable name)")
    hil.add_argument("--rate-hz", type=_args.count, default=500, help="telemetry rate (default 500)")
    hil.add_argument(
        "--watchdog-ms", type=_args.count, default=200, help="watchdog (wall-clock ms, default 200)"
    )
    hil.add_argument("--speed", type=_speed, default=1.0, help="device clock / wall clock (default 1)")
    hil.add_argument(
        "--hold-ms",
        type=_args.non_negative,
        default=50.0,
        help="longest wall-clock wait after an apex for the next command, the device clock paused (0: none)",
    )
    hil.add_argument("--duration-s", type=_args.positive, help="stop after this much device time")
    hil.add_argument("--log", metavar="FILE", help="the device's own log (.csv or .parquet)")
    hil.set_defaults(func=cmd_hil)

    ctl = sub.add_parser(
        "control",
        help="run a controller for N hops against the simulator or a serial device, logging everything",
        epilog="example: hopper control --plant serial:///dev/pts/3 --controller pd --setpoint 0.2 "
        "--hops 20 --log run.parquet --plot apex.png",
    )
    common(ctl)
    ctl.add_argument("--plant", default="sim", help="sim, serial://PORT (any pyserial URL) or a device path")
    ctl.add_argument("--controller", default="pd", help=f"one of {sorted(CONTROLLERS)} (default pd)")
    ctl.add_argument("--setpoint", default="0.2", help="apex foot elevation (m), or a schedule 0:0.15,10:0.2")
    ctl.add_argument("--hops", type=_args.count, default=20)
    ctl.add_argument("--kp", type=_args.finite)
    ctl.add_argument("--ki", type=_args.finite)
    ctl.add_argument("--kd", type=_args.finite)
    ctl.add_argument("--initial", type=_args.finite, help="control of the first hop (m or duty)")
    ctl.add_argument("--rate-hz", type=_rate_hz, default=500.0, help="telemetry rate (default 500)")
    ctl.add_argument("--watchdog-ms", type=_args.count, default=200, help="device watchdog to configure (ms)")
    ctl.add_argument("--baud", type=_args.count, default=115200, help="serial line speed (default 115200)")
    ctl.add_argument(
        "--hop-timeout-s", type=_args.positive, default=5.0, help="longest wait for an apex report"
    )
    ctl.add_argument(
        "--connect-timeout-s",
        type=_args.positive,
        default=3.0,
        help="longest wait for the device's hello (default 3: a board that resets when its port "
        "opens boots for about a second first)",
    )
    ctl.add_argument("--log", metavar="FILE", help="telemetry log (.csv or .parquet) and its .hops sibling")
    ctl.add_argument("--plot", metavar="PNG", help="save the apex heights per hop vs the set-point")
    ctl.add_argument(
        "--live", action="store_true", help="a live window of the apex heights (needs a display)"
    )
    ctl.set_defaults(func=cmd_control)
