"""Independent reference implementation of the hopper model with numpy and scipy.

Test code only: it is written from the model's equations (contacts as one-sided
spring-dampers, stick/slip dry friction, orifice flow with hose attenuation, polytropic
chamber) and the hybrid hop cycle, and never calls the Rust code. The continuous dynamics
are integrated mode by mode with :func:`scipy.integrate.solve_ivp`; every mode change is a
terminal event after which the integration restarts from the event state in the new modes;
valve switching (actuation delay, PWM edges) happens at known times, so the integration
runs piecewise between them.

State: ``[foot height, foot velocity, body height, body velocity, chamber pressure]`` (SI,
pressure absolute), as in the Rust model.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp

try:
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python < 3.11
    import tomli as tomllib  # type: ignore[no-redef]

REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_PRESET = REPO_ROOT / "crates" / "hopper-core" / "presets" / "default.toml"

#: atol_i = rtol * ATOL_SCALE[i] (m, m/s, m, m/s, Pa), the same scaling as the simulator's default.
ATOL_SCALE = (1e-2, 10.0, 1e-2, 10.0, 1e4)

FOOT_Y, FOOT_V, BODY_Y, BODY_V, PRESSURE = range(5)

# Friction modes.
OFF = "off"
STICK = "stick"
SLIP_EXTENDING = "slip_extending"
SLIP_RETRACTING = "slip_retracting"

# Valve states.
CLOSED = "closed"
SUPPLY = "supply"
EXHAUST = "exhaust"

#: An inactive end stop engages only beyond this penetration (m): keeps a guard that sits at
#: zero up to rounding (a stroke held at the end stop in stick) from counting as crossings.
STOP_DEPTH_EPS_M = 1e-12
#: The same for the ground (whose depth has no rounding noise): a foot starting at zero height.
GROUND_DEPTH_EPS_M = 1e-15
#: The compression counts as started once the stroke rate is below -this (m/s).
RATE_EPS_M_S = 1e-12
#: Pressure maxima are located where dP/dt = -this (Pa/s).
PRESSURE_RATE_EPS_PA_S = 1e-6
#: Events closer than this (s) to the end of a segment count as simultaneous.
SIMULTANEOUS_S = 1e-12
MAX_EVENTS_PER_INSTANT = 64


def load_params(source: str | Path | dict[str, Any] | None = None) -> dict[str, Any]:
    """Parameter dict from the default preset, a TOML file, or a dict overriding the default."""
    with open(DEFAULT_PRESET, "rb") as fh:
        params: dict[str, Any] = tomllib.load(fh)
    if source is None:
        pass
    elif isinstance(source, dict):
        params.update({k: v for k, v in source.items() if k != "base"})
    else:
        with open(source, "rb") as fh:
            params.update({k: v for k, v in tomllib.load(fh).items() if k != "base"})
    return {k: (v if isinstance(v, str) else float(v)) for k, v in params.items()}


@dataclass(frozen=True)
class Modes:
    ground: bool
    bottom_stop: bool
    top_stop: bool
    friction: str
    valve: str


class Model:
    """Forces, right-hand side, Jacobian, guards and energy of one parameter set."""

    def __init__(self, params: dict[str, Any] | None = None) -> None:
        p = load_params(params)
        self.p = p
        self.ml = p["leg_mass_kg"]
        self.mb = p["body_mass_kg"]
        self.mt = self.ml + self.mb
        self.g = p["gravity_m_s2"]
        self.L = p["stroke_m"]
        self.off = p["body_cog_offset_m"]
        self.kx = p["stop_stiffness_n_m"]
        self.cx = p["stop_damping_n_s_m"]
        self.kg = p["ground_stiffness_n_m"]
        self.cg = p["ground_damping_n_s_m"]
        self.fs = p["static_friction_n"]
        self.fd = p["dynamic_friction_n"]
        self.beta = p["viscous_friction_n_s_m"]
        self.area = p["piston_area_m2"]
        self.v0 = p["dead_volume_m3"]
        self.ps = p["supply_pressure_pa"]
        self.pa = p["atmospheric_pressure_pa"]
        self.alpha = p["polytropic_chamber"]
        self.alpha_in = p["polytropic_inflow"]
        self.alpha_ex = p["polytropic_exhaust"]
        self.rt = p["gas_constant_j_kg_k"] * p["air_temperature_k"]
        self.dry = self.fs > 0.0 or self.fd > 0.0
        k = p["heat_capacity_ratio"]
        r = p["gas_constant_j_kg_k"]
        self.k = k
        self.c1 = math.sqrt(k / r * (2.0 / (k + 1.0)) ** ((k + 1.0) / (k - 1.0)))
        self.c2 = math.sqrt(2.0 * k / (r * (k - 1.0)))
        self.r_crit = (2.0 / (k + 1.0)) ** (k / (k - 1.0))
        self.r_lin = p["flow_linearisation_ratio"]
        self.lin_slope = self._psi_subsonic(self.r_lin)[0] / (1.0 - self.r_lin)
        self.gain = p["discharge_coefficient"] * p["valve_port_area_m2"] / math.sqrt(p["air_temperature_k"])
        self.hose_pa = self._hose_constant()

    # ----------------------------------------------------------------- gas flow
    def _psi_subsonic(self, r: float) -> tuple[float, float]:
        k = self.k
        a = r ** (1.0 / k)
        b = r ** ((k - 1.0) / k)
        s = math.sqrt(max(1.0 - b, 0.0))
        value = self.c2 * a * s
        da = a / (k * r)
        db = b * (k - 1.0) / (k * r)
        return value, self.c2 * (da * s - a * db / (2.0 * max(s, 1e-300)))

    def psi(self, r: float) -> tuple[float, float]:
        """Normalised flow function of the pressure ratio P_down / P_up, and its derivative."""
        if r <= self.r_crit:
            return self.c1, 0.0
        if r < self.r_lin:
            return self._psi_subsonic(r)
        if r < 1.0:
            return self.lin_slope * (1.0 - r), -self.lin_slope
        return 0.0, 0.0

    def _hose_constant(self) -> float:
        p = self.p
        mu = p["air_viscosity_pa_s"]
        d = p["hose_diameter_m"]
        per_resistance = self.rt * p["hose_length_m"] / (2.0 * p["speed_of_sound_m_s"])
        if p["hose_flow_regime"] == "laminar":
            return 32.0 * mu / d**2 * per_resistance
        # Turbulent: Blasius resistance at the Reynolds number of the attenuated choked supply
        # flow, which depends on the attenuation itself; solved by bisection on phi in (0, 1].
        unattenuated = self.gain * self.ps * self.c1

        def resistance(phi: float) -> float:
            reynolds = 4.0 * unattenuated * phi / (math.pi * d * mu)
            return 0.158 * mu * reynolds**0.75 / d**2

        def residual(phi: float) -> float:
            return phi - math.exp(-resistance(phi) * per_resistance / self.ps)

        lo, hi = 0.0, 1.0
        if residual(hi) > 0.0:
            for _ in range(100):
                mid = 0.5 * (lo + hi)
                if residual(mid) > 0.0:
                    hi = mid
                else:
                    lo = mid
        return resistance(hi) * per_resistance

    def mass_flow(self, p_up: float, p_down: float) -> tuple[float, float, float]:
        """Mass flow (kg/s) from p_up to p_down and its derivatives in p_up and p_down."""
        if p_down >= p_up or self.gain == 0.0:
            return 0.0, 0.0, 0.0
        r = p_down / p_up
        psi, dpsi = self.psi(r)
        phi = math.exp(-self.hose_pa / p_up)
        dphi = phi * self.hose_pa / p_up**2
        m = self.gain * phi * p_up * psi
        d_up = self.gain * ((dphi * p_up + phi) * psi - phi * r * dpsi)
        d_down = self.gain * phi * dpsi
        return m, d_up, d_down

    def flow_term(self, valve: str, pressure: float) -> tuple[float, float]:
        """sum(alpha_i mdot_i) into the chamber and its derivative in the chamber pressure."""
        if valve == CLOSED:
            return 0.0, 0.0
        source = self.ps if valve == SUPPLY else self.pa
        if source >= pressure:
            m, _, d_down = self.mass_flow(source, pressure)
            return self.alpha_in * m, self.alpha_in * d_down
        m, d_up, _ = self.mass_flow(pressure, source)
        return -self.alpha_ex * m, -self.alpha_ex * d_up

    # ----------------------------------------------------------------- kinematics and forces
    def stroke(self, y) -> float:
        return y[BODY_Y] - y[FOOT_Y] - self.off

    def stroke_rate(self, y) -> float:
        return y[BODY_V] - y[FOOT_V]

    def volume(self, y) -> float:
        return self.v0 + self.area * self.stroke(y)

    def com_velocity(self, y) -> float:
        return (self.ml * y[FOOT_V] + self.mb * y[BODY_V]) / self.mt

    def contact_kinematics(self, y) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float]]:
        """(depth, depth rate) of the ground, bottom stop and top stop contacts."""
        x = self.stroke(y)
        xr = self.stroke_rate(y)
        return (-y[FOOT_Y], -y[FOOT_V]), (-x, -xr), (x - self.L, xr)

    def contact_forces(self, modes: Modes, y) -> tuple[float, float, float]:
        """Ground (up on foot), bottom stop (body up, leg down), top stop (body down, leg up)."""
        (gd, gr), (bd, br), (td, tr) = self.contact_kinematics(y)
        ground = self.kg * gd + self.cg * gr if modes.ground else 0.0
        bottom = self.kx * bd + self.cx * br if modes.bottom_stop else 0.0
        top = self.kx * td + self.cx * tr if modes.top_stop else 0.0
        return ground, bottom, top

    def friction_to_stick(self, modes: Modes, y) -> float:
        """Friction on the body that gives leg and body the same acceleration."""
        ground, bottom, top = self.contact_forces(modes, y)
        gas = self.area * (y[PRESSURE] - self.pa)
        return self.mb * ground / self.mt - (gas + bottom - top)

    def friction_on_body(self, modes: Modes, y) -> float:
        viscous = -self.beta * self.stroke_rate(y)
        if modes.friction == STICK:
            return self.friction_to_stick(modes, y)
        if modes.friction == SLIP_EXTENDING:
            return viscous - self.fd
        if modes.friction == SLIP_RETRACTING:
            return viscous + self.fd
        return viscous

    def rhs(self, modes: Modes, y) -> np.ndarray:
        ground, bottom, top = self.contact_forces(modes, y)
        if modes.friction == STICK:
            a_leg = a_body = ground / self.mt - self.g
        else:
            internal = self.area * (y[PRESSURE] - self.pa) + bottom - top + self.friction_on_body(modes, y)
            a_leg = (ground - internal) / self.ml - self.g
            a_body = internal / self.mb - self.g
        flow, _ = self.flow_term(modes.valve, y[PRESSURE])
        dp = (self.rt * flow - self.alpha * y[PRESSURE] * self.area * self.stroke_rate(y)) / self.volume(y)
        return np.array([y[FOOT_V], a_leg, y[BODY_V], a_body, dp])

    def jacobian(self, modes: Modes, y) -> np.ndarray:
        jac = np.zeros((5, 5))
        jac[FOOT_Y, FOOT_V] = 1.0
        jac[BODY_Y, BODY_V] = 1.0
        d_stroke = np.array([-1.0, 0.0, 1.0, 0.0, 0.0])
        d_rate = np.array([0.0, -1.0, 0.0, 1.0, 0.0])
        d_ground = np.zeros(5)
        if modes.ground:
            d_ground[FOOT_Y] = -self.kg
            d_ground[FOOT_V] = -self.cg
        if modes.friction == STICK:
            jac[FOOT_V] = d_ground / self.mt
            jac[BODY_V] = d_ground / self.mt
        else:
            d_internal = np.zeros(5)
            d_internal[PRESSURE] = self.area
            if modes.bottom_stop:
                d_internal -= self.kx * d_stroke + self.cx * d_rate
            if modes.top_stop:
                d_internal -= self.kx * d_stroke + self.cx * d_rate
            d_internal -= self.beta * d_rate
            jac[FOOT_V] = (d_ground - d_internal) / self.ml
            jac[BODY_V] = d_internal / self.mb
        vol = self.volume(y)
        rate = self.stroke_rate(y)
        flow, d_flow = self.flow_term(modes.valve, y[PRESSURE])
        dp = (self.rt * flow - self.alpha * y[PRESSURE] * self.area * rate) / vol
        jac[PRESSURE] = -dp * self.area / vol * d_stroke - self.alpha * y[PRESSURE] * self.area / vol * d_rate
        jac[PRESSURE, PRESSURE] = (self.rt * d_flow - self.alpha * self.area * rate) / vol
        return jac

    # ----------------------------------------------------------------- guards and modes
    @staticmethod
    def contact_guard(
        active: bool, stiffness: float, damping: float, depth: float, rate: float, eps: float = 0.0
    ) -> float:
        """Positive when the contact's mode no longer holds: an active contact opens when its
        force stops pushing, an inactive one closes when it penetrates (by more than eps)
        with a pushing force."""
        force = stiffness * depth + damping * rate
        if active:
            return -force
        return min(depth - eps, force)

    def guards(self, modes: Modes, y) -> list[float]:
        """Physical guards [ground, bottom stop, top stop, friction]; positive = mode violated."""
        (gd, gr), (bd, br), (td, tr) = self.contact_kinematics(y)
        rate = self.stroke_rate(y)
        if modes.friction == OFF:
            fr = -1.0
        elif modes.friction == SLIP_EXTENDING:
            fr = -rate
        elif modes.friction == SLIP_RETRACTING:
            fr = rate
        else:
            fr = abs(self.friction_to_stick(modes, y)) - self.fs
        return [
            self.contact_guard(modes.ground, self.kg, self.cg, gd, gr, GROUND_DEPTH_EPS_M),
            self.contact_guard(modes.bottom_stop, self.kx, self.cx, bd, br, STOP_DEPTH_EPS_M),
            self.contact_guard(modes.top_stop, self.kx, self.cx, td, tr, STOP_DEPTH_EPS_M),
            fr,
        ]

    def lock(self, modes: Modes, y: np.ndarray, allow_stick: bool = True) -> Modes:
        """Stick entry at zero relative velocity: equal velocities (momentum conserved), then
        stick if the static level holds, else slip the way the relative acceleration points."""
        v = self.com_velocity(y)
        y[FOOT_V] = v
        y[BODY_V] = v
        locked = replace(modes, friction=STICK)
        needed = self.friction_to_stick(locked, y)
        if allow_stick and abs(needed) <= self.fs:
            return locked
        # needed < 0: holding would take friction pulling the body down, so the body slides up.
        return replace(modes, friction=SLIP_EXTENDING if needed < 0.0 else SLIP_RETRACTING)

    def consistent_modes(self, y: np.ndarray, valve: str) -> Modes:
        (gd, gr), (bd, br), (td, tr) = self.contact_kinematics(y)
        modes = Modes(
            ground=self.contact_guard(False, self.kg, self.cg, gd, gr) > 0.0,
            bottom_stop=self.contact_guard(False, self.kx, self.cx, bd, br) > 0.0,
            top_stop=self.contact_guard(False, self.kx, self.cx, td, tr) > 0.0,
            friction=OFF,
            valve=valve,
        )
        if self.dry:
            rate = self.stroke_rate(y)
            if rate > 0.0:
                modes = replace(modes, friction=SLIP_EXTENDING)
            elif rate < 0.0:
                modes = replace(modes, friction=SLIP_RETRACTING)
            else:
                modes = self.lock(modes, y)
        return modes

    def pwm_off_valve(self) -> str:
        return EXHAUST if self.p["pwm_off_state"] == "exhaust" else CLOSED

    def energy(self, modes: Modes, y) -> float:
        kinetic = 0.5 * self.ml * y[FOOT_V] ** 2 + 0.5 * self.mb * y[BODY_V] ** 2
        gravity = self.g * (self.ml * y[FOOT_Y] + self.mb * y[BODY_Y])
        (gd, _), (bd, _), (td, _) = self.contact_kinematics(y)
        springs = 0.0
        if modes.ground:
            springs += 0.5 * self.kg * gd**2
        if modes.bottom_stop:
            springs += 0.5 * self.kx * bd**2
        if modes.top_stop:
            springs += 0.5 * self.kx * td**2
        vol = self.volume(y)
        pressure = y[PRESSURE]
        if abs(self.alpha - 1.0) < 1e-12:
            gas = pressure * vol * math.log(pressure / self.pa)
        else:
            gas = pressure * vol / (self.alpha - 1.0)
        return kinetic + gravity + springs + gas + self.pa * vol


def energy(params: dict[str, Any] | Model | None, state, modes: Modes) -> float:
    """Total energy (J) mirroring ``Model::energy``: kinetic, gravitational, active contact
    springs and the gas's available work P V / (alpha - 1) + P_a V."""
    model = params if isinstance(params, Model) else Model(params)
    return model.energy(modes, np.asarray(state, dtype=float))


class ValveDriver:
    """Delayed commands (in order) and PWM edges while supplying; ``state`` is the physical valve."""

    MAX_PENDING = 8

    def __init__(self, initial: str, delay_s: float, pwm_frequency_hz: float, off_state: str) -> None:
        self.delay = delay_s
        self.period = 1.0 / pwm_frequency_hz
        self.off_state = off_state
        self.pending: list[tuple[float, tuple[str, float]]] = []
        self.pwm: dict[str, Any] | None = None
        self.state = initial

    def command(self, t: float, command: tuple[str, float]) -> None:
        if self.delay == 0.0:
            self._apply(t, command)
            return
        if len(self.pending) == self.MAX_PENDING:
            self.pending.pop(0)
        self.pending.append((t + self.delay, command))

    def _next_edge(self) -> float:
        if self.pwm is None:
            return math.inf
        pwm = self.pwm
        frac = pwm["duty"] if pwm["on"] else 1.0
        return pwm["start"] + (pwm["cycle"] + frac) * self.period

    def next_event(self) -> float:
        pending = self.pending[0][0] if self.pending else math.inf
        return min(pending, self._next_edge())

    def advance(self, t: float) -> None:
        while True:
            pending = self.pending[0][0] if self.pending else math.inf
            edge = self._next_edge()
            if pending <= t and pending <= edge:
                at, command = self.pending.pop(0)
                self._apply(at, command)
            elif edge <= t:
                assert self.pwm is not None
                if self.pwm["on"]:
                    self.pwm["on"] = False
                    self.state = self.off_state
                else:
                    self.pwm["on"] = True
                    self.pwm["cycle"] += 1
                    self.state = SUPPLY
            else:
                return

    def _apply(self, at: float, command: tuple[str, float]) -> None:
        kind, duty = command
        self.pwm = None
        if kind == "supply":
            if duty >= 1.0:
                self.state = SUPPLY
            elif duty <= 0.0:
                self.state = self.off_state
            else:
                self.pwm = {"start": at, "duty": duty, "cycle": 0, "on": True}
                self.state = SUPPLY
        elif kind == "exhaust":
            self.state = EXHAUST
        else:
            self.state = CLOSED


HOP_FIELDS = (
    "control",
    "start_time_s",
    "touchdown_time_s",
    "pressurise_time_s",
    "liftoff_time_s",
    "exhaust_time_s",
    "apex_time_s",
    "apex_foot_height_m",
    "apex_body_height_m",
    "apex_stroke_m",
    "min_stroke_m",
    "max_stroke_m",
    "peak_pressure_pa",
    "apex_energy_j",
    "events",
    "segments",
)

# Terminal event kinds, in the priority order in which simultaneous ones are applied.
GROUND, BOTTOM, TOP, FRICTION, STROKE_TRIGGER, COMPRESSION, APEX = range(7)


class ReferenceSimulation:
    """The hybrid hop cycle integrated with solve_ivp, one mode at a time."""

    def __init__(
        self,
        params: dict[str, Any] | None,
        rtol: float,
        atol_scale=ATOL_SCALE,
        method: str = "LSODA",
        timing: str = "stroke",
        initial_foot_height_m: float = 0.05,
        initial_stroke_m: float | None = None,
        exhaust_delay_after_liftoff_s: float = 0.0,
        hop_timeout_s: float = 5.0,
        use_jacobian: bool = True,
    ) -> None:
        if timing not in ("stroke", "touchdown", "closed"):
            raise ValueError(f"unknown timing {timing!r}")
        if method not in ("LSODA", "Radau", "BDF", "RK45", "DOP853"):
            raise ValueError(f"unsupported method {method!r}")
        self.model = m = Model(params)
        self.rtol = rtol
        self.atol = np.asarray(atol_scale, dtype=float) * rtol
        self.method = method
        self.timing = timing
        self.exhaust_delay = exhaust_delay_after_liftoff_s
        self.hop_timeout = hop_timeout_s
        self.use_jacobian = use_jacobian and method in ("LSODA", "Radau", "BDF")
        reduced = m.ml * m.mb / m.mt
        half_periods = (math.pi * math.sqrt(m.ml / m.kg), math.pi * math.sqrt(reduced / m.kx))
        # solve_ivp sees only sign changes between step ends: keep a step well inside the
        # shortest contact half-period so that no contact can open and close within one step.
        self.max_step = min(0.05, 0.25 * min(half_periods))
        stroke = m.L if initial_stroke_m is None else initial_stroke_m
        foot = initial_foot_height_m
        self.t = 0.0
        self.y = np.array([foot, 0.0, foot + m.off + stroke, 0.0, m.pa])
        initial_valve = CLOSED if timing == "closed" else EXHAUST
        self.modes = m.consistent_modes(self.y, initial_valve)
        self.valve = ValveDriver(
            initial_valve, m.p["valve_delay_s"], m.p["pwm_frequency_hz"], m.pwm_off_valve()
        )
        self.hops_done = 0
        self.last_event_t = -math.inf
        self.events_at_instant = 0
        self.rhs_evaluations = 0
        self.steps = 0

    # ----------------------------------------------------------------- hop bookkeeping
    def clamp_control(self, control: float) -> float:
        p = self.model.p
        if self.timing == "closed":
            return control if math.isfinite(control) else math.nan
        if not math.isfinite(control):
            raise ValueError(f"control must be finite, got {control}")
        if self.timing == "stroke":
            return min(max(control, p["control_stroke_min_m"]), p["control_stroke_max_m"])
        return min(max(control, p["duty_cycle_min"]), p["duty_cycle_max"])

    def begin_hop(self, control: float) -> None:
        control = self.clamp_control(control)
        self.rec: dict[str, float] = dict.fromkeys(HOP_FIELDS, math.nan)
        self.rec.update(
            control=control,
            start_time_s=self.t,
            min_stroke_m=math.inf,
            max_stroke_m=-math.inf,
            peak_pressure_pa=-math.inf,
            events=0,
            segments=0,
        )
        self.touched_down = self.modes.ground
        self.supply_commanded = False
        self.exhaust_commanded = False
        self.apex_armed = False
        self.compressing = False
        self.exhaust_due = math.inf
        self.hop_done = False
        if self.touched_down:
            self.rec["touchdown_time_s"] = self.t
            self._on_touchdown_command()
        self._extremes(self.y)
        self._discrete_update(())

    def _extremes(self, y) -> None:
        stroke = self.model.stroke(y)
        rec = self.rec
        rec["min_stroke_m"] = min(rec["min_stroke_m"], stroke)
        rec["max_stroke_m"] = max(rec["max_stroke_m"], stroke)
        rec["peak_pressure_pa"] = max(rec["peak_pressure_pa"], y[PRESSURE])

    def _count_event(self) -> None:
        self.rec["events"] += 1
        if self.t - self.last_event_t <= SIMULTANEOUS_S * max(abs(self.t), 1.0):
            self.events_at_instant += 1
        else:
            self.events_at_instant = 1
            self.last_event_t = self.t
        if self.events_at_instant > MAX_EVENTS_PER_INSTANT:
            raise RuntimeError(f"chattering at t = {self.t}: state {self.y}, modes {self.modes}")

    def _command_supply(self, duty: float) -> None:
        self.supply_commanded = True
        self.rec["pressurise_time_s"] = self.t
        self.valve.command(self.t, ("supply", duty))
        self.modes = replace(self.modes, valve=self.valve.state)

    def _command_exhaust(self) -> None:
        self.exhaust_commanded = True
        self.rec["exhaust_time_s"] = self.t
        self.valve.command(self.t, ("exhaust", 0.0))
        self.modes = replace(self.modes, valve=self.valve.state)

    def _on_touchdown_command(self) -> None:
        if self.timing == "touchdown" and not self.supply_commanded:
            self._command_supply(self.rec["control"])

    def _stroke_trigger_armed(self) -> bool:
        return self.timing == "stroke" and self.touched_down and not self.supply_commanded

    # ----------------------------------------------------------------- guards of the hop cycle
    def _stroke_trigger(self, y) -> float:
        m = self.model
        bottom = m.stroke_rate(y) if self.compressing else -1.0
        return max(self.rec["control"] - m.stroke(y), bottom)

    def _cycle_guards(self, y) -> list[float]:
        """All guards at a state, by kind; -1 where a guard is not armed."""
        g = self.model.guards(self.modes, y)
        g.append(self._stroke_trigger(y) if self._stroke_trigger_armed() else -1.0)
        armed = self._stroke_trigger_armed() and not self.compressing
        g.append(-self.model.stroke_rate(y) - RATE_EPS_M_S if armed else -1.0)
        g.append(-self.model.com_velocity(y) if self.apex_armed else -1.0)
        return g

    def _fire(self, kind: int) -> None:
        m = self.model
        if kind in (GROUND, BOTTOM, TOP):
            name = ("ground", "bottom_stop", "top_stop")[kind]
            self.modes = replace(self.modes, **{name: not getattr(self.modes, name)})
            if kind == GROUND:
                if self.modes.ground:
                    self.apex_armed = False
                    if not self.touched_down:
                        self.touched_down = True
                        self.rec["touchdown_time_s"] = self.t
                        self._on_touchdown_command()
                else:
                    self.rec["liftoff_time_s"] = self.t
                    self.apex_armed = m.com_velocity(self.y) > 0.0
                    if self.supply_commanded and not self.exhaust_commanded:
                        if self.exhaust_delay == 0.0:
                            self._command_exhaust()
                        else:
                            self.exhaust_due = self.t + self.exhaust_delay
        elif kind == FRICTION:
            before = self.modes.friction
            # At a slip guard the relative velocity is zero (up to the root tolerance): lock;
            # at the stick guard the static level is exceeded: slip, whichever side of the
            # root the located state lies on.
            self.modes = m.lock(self.modes, self.y, allow_stick=before != STICK)
            bottom = before == SLIP_RETRACTING and self.modes.friction != before
            if bottom and self._stroke_trigger_armed():
                self._command_supply(m.p["duty_cycle"])
        elif kind == STROKE_TRIGGER:
            self._command_supply(self.model.p["duty_cycle"])
        elif kind == COMPRESSION:
            self.compressing = True
        else:
            self._finish_hop()

    def _discrete_update(self, fired: tuple[int, ...]) -> None:
        """Applies the events located at this instant (in priority order), then every guard
        that is positive in the new modes, until none is. A contact toggled here is not
        re-examined at this instant: its new guard starts at its root, on either side."""
        toggled: set[int] = set()
        for kind in sorted(fired):
            self._count_event()
            self._fire(kind)
            if kind <= TOP:
                toggled.add(kind)
            if self.hop_done:
                return
        for _ in range(16):
            g = self._cycle_guards(self.y)
            positive = [i for i, v in enumerate(g) if v > 0.0 and i not in toggled]
            if not positive:
                break
            kind = positive[0]
            self._count_event()
            self._fire(kind)
            if kind <= TOP:
                toggled.add(kind)
            if self.hop_done:
                return
        else:
            raise RuntimeError(f"inconsistent modes at t = {self.t}: {self.modes}, state {self.y}")
        if self.touched_down and not self.compressing and self._stroke_trigger_armed():
            if self.model.stroke_rate(self.y) < -RATE_EPS_M_S or self.modes.friction == SLIP_RETRACTING:
                self.compressing = True

    def _finish_hop(self) -> None:
        m = self.model
        rec = self.rec
        rec["apex_time_s"] = self.t
        rec["apex_foot_height_m"] = self.y[FOOT_Y]
        rec["apex_body_height_m"] = self.y[BODY_Y]
        rec["apex_stroke_m"] = m.stroke(self.y)
        rec["apex_energy_j"] = m.energy(self.modes, self.y)
        self.apex_armed = False
        self.hop_done = True
        self.hops_done += 1

    # ----------------------------------------------------------------- integration
    def _segment(self, t_end: float) -> None:
        """Integrates in the current modes to t_end or the first terminal event."""
        m = self.model
        modes = self.modes
        trigger_armed = self._stroke_trigger_armed()

        def fun(t, y):
            self.rhs_evaluations += 1
            return m.rhs(modes, y)

        events: list[Callable[[float, np.ndarray], float]] = []
        kinds: list[int] = []

        def add(kind: int, g: Callable[[float, np.ndarray], float], terminal: bool, direction: float) -> None:
            g.terminal = terminal  # type: ignore[attr-defined]
            g.direction = direction  # type: ignore[attr-defined]
            events.append(g)
            kinds.append(kind)

        for i in range(4):
            if i == FRICTION and modes.friction == OFF:
                continue
            add(i, lambda t, y, i=i: m.guards(modes, y)[i], True, 1.0)
        if trigger_armed:
            add(STROKE_TRIGGER, lambda t, y: self._stroke_trigger(y), True, 1.0)
        if trigger_armed and not self.compressing:
            add(COMPRESSION, lambda t, y: -m.stroke_rate(y) - RATE_EPS_M_S, True, 1.0)
        if self.apex_armed:
            add(APEX, lambda t, y: -m.com_velocity(y), True, 1.0)
        # Extremes of the stroke (zero stroke rate) and pressure maxima, recorded exactly. The
        # small offsets keep a quantity that is identically zero (no relative motion, pressure
        # at equilibrium) from counting as a crossing.
        n_terminal = len(events)
        if modes.friction != STICK:
            add(-1, lambda t, y: m.stroke_rate(y) - RATE_EPS_M_S, False, 1.0)
            add(-1, lambda t, y: m.stroke_rate(y) + RATE_EPS_M_S, False, -1.0)
        add(-1, lambda t, y: m.rhs(modes, y)[PRESSURE] + PRESSURE_RATE_EPS_PA_S, False, -1.0)

        kwargs: dict[str, Any] = {}
        if self.use_jacobian:
            kwargs["jac"] = lambda t, y: m.jacobian(modes, y)
        sol = solve_ivp(
            fun,
            (self.t, t_end),
            self.y,
            method=self.method,
            rtol=self.rtol,
            atol=self.atol,
            max_step=self.max_step,
            events=events,
            **kwargs,
        )
        if sol.status < 0:
            raise RuntimeError(f"solve_ivp failed at t = {sol.t[-1]}: {sol.message}")
        self.steps += len(sol.t) - 1
        self.rec["segments"] += 1
        for k in range(n_terminal, len(events)):
            for ye in sol.y_events[k]:
                self._extremes(ye)
        if sol.status == 1:
            t_hit = min(te[0] for te in sol.t_events[:n_terminal] if len(te))
            fired = tuple(
                kinds[k]
                for k in range(n_terminal)
                if len(sol.t_events[k]) and sol.t_events[k][-1] - t_hit <= SIMULTANEOUS_S
            )
            k_hit = next(
                k for k in range(n_terminal) if len(sol.t_events[k]) and sol.t_events[k][-1] == t_hit
            )
            self.t = float(t_hit)
            self.y = np.array(sol.y_events[k_hit][-1], dtype=float)
            self._check_state()
            self._extremes(self.y)
            self._discrete_update(fired)
        else:
            self.t = t_end
            self.y = np.array(sol.y[:, -1], dtype=float)
            self._check_state()
            self._extremes(self.y)
            if self.touched_down and not self.compressing and m.stroke_rate(self.y) < -RATE_EPS_M_S:
                self.compressing = True

    def _check_state(self) -> None:
        if not np.all(np.isfinite(self.y)):
            raise RuntimeError(f"non-finite state at t = {self.t}: {self.y}")
        if self.model.volume(self.y) <= 0.0:
            raise RuntimeError(f"chamber volume collapsed at t = {self.t}: {self.y}")

    def _time_events(self) -> None:
        if self.exhaust_due <= self.t:
            self.exhaust_due = math.inf
            self._command_exhaust()
        before = self.valve.state
        self.valve.advance(self.t)
        if self.valve.state != before:
            self.modes = replace(self.modes, valve=self.valve.state)
            self._count_event()
        self._discrete_update(())

    def advance_hop(self) -> bool:
        """Integrates to the apex that ends the hop in progress; False if it stalls."""
        deadline = self.rec["start_time_s"] + self.hop_timeout
        while not self.hop_done:
            t_event = min(self.valve.next_event(), self.exhaust_due)
            t_stop = min(t_event, deadline)
            if self.t >= t_stop:
                if self.t >= t_event:
                    self._time_events()
                    continue
                return False
            self._segment(t_stop)
        return True


def simulate_reference(
    params: dict[str, Any] | None,
    hops: int,
    control: float,
    rtol: float,
    atol_scale=ATOL_SCALE,
    method: str = "LSODA",
    timing: str = "stroke",
    initial_foot_height_m: float = 0.05,
    **options: Any,
) -> dict[str, np.ndarray]:
    """Runs ``hops`` hops with a fixed control; returns one array per hop field (plus
    ``status``, ``rhs_evaluations`` and ``steps`` as 0-d entries)."""
    sim = ReferenceSimulation(
        params,
        rtol,
        atol_scale=atol_scale,
        method=method,
        timing=timing,
        initial_foot_height_m=initial_foot_height_m,
        **options,
    )
    records = []
    status = "completed"
    for _ in range(hops):
        sim.begin_hop(control)
        if not sim.advance_hop():
            status = "stalled"
            break
        records.append(sim.rec)
    out: dict[str, Any] = {name: np.array([r[name] for r in records], dtype=float) for name in HOP_FIELDS}
    out["status"] = np.array(status)
    out["final_state"] = sim.y.copy()
    out["final_time_s"] = np.array(sim.t)
    out["rhs_evaluations"] = np.array(sim.rhs_evaluations)
    out["steps"] = np.array(sim.steps)
    return out
