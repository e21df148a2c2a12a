"""The recommended identification experiments (`hopper identify --plan`)."""

from __future__ import annotations

PLAN = [
    {
        "name": "drop",
        "what": "drop test: valve closed (chamber sealed at atmospheric pressure), leg hanging at full "
        "stroke, released at rest from a foot height of 0.3 m; log 5 s from the release",
        "make": "hopper identify --make-log drop.parquet --experiment drop --height 0.3 --duration 5",
        "informs": "ground contact stiffness and damping, end-stop damping, dynamic friction (the "
        "impact, the air spring's rebound and its decay); with the hops log, viscous friction too",
    },
    {
        "name": "hops",
        "what": "open-loop hops from standing under stroke timing at fixed controls (e.g. 0.13 m, then "
        "0.12 and 0.14 m), supply when the encoder stroke falls to the control, exhaust at lift-off; "
        "log 20 s",
        "make": "hopper identify --make-log hops.parquet --experiment hops --controls 0.13,0.12,0.14 "
        "--duration 20",
        "informs": "friction while the chamber fills and the leg extends, contact damping at every "
        "touchdown, valve delay and supply flow",
    },
]


def plan_text() -> str:
    """The plan as text: what to run, what each experiment tells, and the log to record."""
    lines = [
        "Recommended experiments for hopper identify (log format v1 at 500 Hz: t_s, stroke_m,",
        "body_height_m and the commanded valve; the log starts with the robot at rest):",
        "",
    ]
    for i, step in enumerate(PLAN, 1):
        lines += [
            f"{i}. {step['what']}.",
            f"   informs: {step['informs']}",
            f"   try it on the simulator: {step['make']}",
            "",
        ]
    lines += [
        "Then fit both logs together, e.g.",
        "   hopper identify drop.parquet hops.parquet --free dynamic_friction_n,viscous_friction_n_s_m,"
        "stop_damping_n_s_m,ground_damping_n_s_m --out fitted.toml --plot fit.png",
        "(static friction acts only while the leg is stuck: these logs do not identify it).",
        "Parameters flagged NOT IDENTIFIABLE need another experiment (or stay at their start value).",
    ]
    return "\n".join(lines)
