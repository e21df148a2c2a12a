//! Invariants of the event handling (docs/solver.md, "Events"): the modes are consistent
//! wherever the integration restarts after a discrete update, even when several guards fire at
//! one instant; steps taken with the ground contact closed respect the contact-period bound; and
//! leg and body stuck together keep their stroke.
//!
//! The simulation's state and modes are public only between calls, so a run is observed after
//! each accepted step by replaying it: a run with `max_steps_per_hop = n` stops with
//! `TooManySteps` right after its n-th accepted step of the hop (its discrete update and any
//! valve switch due then included), and the simulation it leaves is inspected. Runs are
//! deterministic, so the replays with n = 1, 2, ... retrace one run step by step.

use hopper_core::model::{Friction, Modes, State, Valve, BODY_V, FOOT_V, FOOT_Y, PHYSICAL_GUARDS};
use hopper_core::sim::{simulate, RunOptions, RunStatus, Simulation, Stop, Timing};
use hopper_core::{HopperError, Params};

/// The simulation as the integration restarts after one accepted step.
#[derive(Debug, Clone)]
struct Snapshot {
    t: f64,
    y: State,
    stroke: f64,
    modes: Modes,
    commanded: Valve,
    events: u64,
    guards: [f64; PHYSICAL_GUARDS],
}

impl Snapshot {
    fn of(sim: &Simulation) -> Self {
        let (y, modes) = (sim.state(), sim.modes());
        Snapshot {
            t: sim.time_s(),
            y,
            stroke: sim.model().stroke(&y),
            modes,
            commanded: sim.commanded_valve(),
            events: sim.stats().events,
            guards: sim.model().guards(&modes, &y),
        }
    }

    fn relative_velocity(&self) -> f64 {
        self.y[BODY_V] - self.y[FOOT_V]
    }
}

/// The first hop of the simulation that `start(max_steps_per_hop)` builds (the hop begun,
/// ready to advance), observed after `begin_hop` and after each accepted step, up to the apex
/// that ends the hop or `limit` steps.
fn replay(limit: u64, start: impl Fn(u64) -> Simulation) -> Vec<Snapshot> {
    let mut snapshots = vec![Snapshot::of(&start(u64::MAX))];
    for n in 1..=limit {
        let mut sim = start(n);
        match sim.advance(f64::INFINITY, None) {
            Err(HopperError::TooManySteps { steps, .. }) => {
                assert_eq!(steps, n);
                snapshots.push(Snapshot::of(&sim));
            }
            Ok(Stop::Hop(_)) => {
                snapshots.push(Snapshot::of(&sim));
                return snapshots;
            }
            other => panic!("step {n}: {other:?}"),
        }
    }
    snapshots
}

/// A run of `params` and `options` whose first hop has `control`.
fn starter(params: Params, options: RunOptions, control: f64) -> impl Fn(u64) -> Simulation {
    move |n| {
        let options = RunOptions {
            max_steps_per_hop: n,
            ..options.clone()
        };
        let mut sim = Simulation::new(&params, options).unwrap();
        sim.begin_hop(control).unwrap();
        sim
    }
}

/// Checks that every physical guard is <= 0 with the modes at each restart point. The discrete
/// update repeats until no guard is positive, so the bound is exact: no tolerance (a contact
/// guard just crossed is positive by 1e-13 m or less, below any tolerance worth the name).
/// Under stroke timing with `trigger` the stroke trigger is checked too: in the first ground
/// contact of the hop, with the stroke below the trigger, the supply must be commanded.
/// Returns the largest number of events applied at one restart point.
fn assert_consistent(name: &str, snapshots: &[Snapshot], trigger: Option<f64>) -> u64 {
    let mut most = 0;
    let mut contact = 0; // 0 before the first touchdown, 1 in the first contact, 2 after it
    for (k, s) in snapshots.iter().enumerate() {
        let events = if k == 0 {
            0
        } else {
            s.events - snapshots[k - 1].events
        };
        most = most.max(events);
        assert!(
            s.guards.iter().all(|g| *g <= 0.0),
            "{name}: a guard fires at the restart after step {k} (t = {} s, {events} events): \
             guards {:?} in {:?}",
            s.t,
            s.guards,
            s.modes
        );
        contact = match (contact, s.modes.ground) {
            (0, true) => 1,
            (1, false) => 2,
            (c, _) => c,
        };
        if let Some(trigger) = trigger {
            if contact == 1 && s.stroke < trigger {
                assert_eq!(
                    s.commanded,
                    Valve::Supply,
                    "{name}: in contact at t = {} s with the stroke {} m below the trigger {trigger} m",
                    s.t,
                    s.stroke
                );
            }
        }
    }
    most
}

/// The first restart point in ground contact (the touchdown) and the one before it.
fn touchdown(snapshots: &[Snapshot]) -> (&Snapshot, &Snapshot) {
    let k = snapshots
        .iter()
        .position(|s| s.modes.ground)
        .expect("a touchdown");
    (&snapshots[k - 1], &snapshots[k])
}

/// The touchdown's snapshots, asserting that the supply opened in its discrete update (zero
/// valve delay) together with at least `events` events at that instant.
fn supply_opens_at_touchdown(snapshots: &[Snapshot], events: u64) -> (&Snapshot, &Snapshot) {
    let (before, after) = touchdown(snapshots);
    assert_eq!(
        (before.modes.valve, after.modes.valve),
        (Valve::Exhaust, Valve::Supply)
    );
    assert!(after.events - before.events >= events);
    (before, after)
}

fn no_valve_delay() -> Params {
    Params {
        valve_delay_s: 0.0,
        ..Params::default()
    }
}

fn dropped(timing: Timing) -> RunOptions {
    RunOptions {
        timing,
        initial_foot_height_m: 0.05,
        ..RunOptions::default()
    }
}

/// A drop: at touchdown the ground closes and the stick of the flight breaks (the ground's
/// damper force appears at once), two events at one instant.
#[test]
fn a_touchdown_that_breaks_the_stick_leaves_consistent_modes() {
    let snapshots = replay(10_000, starter(Params::default(), dropped(Timing::Stroke), 0.14));
    assert!(assert_consistent("drop", &snapshots, Some(0.14)) >= 2);
    let (before, after) = touchdown(&snapshots);
    assert_eq!(before.modes.friction, Friction::Stick);
    assert_ne!(after.modes.friction, Friction::Stick);
    assert!(after.events - before.events >= 2);
}

/// Zero valve delay, touchdown timing: the valve switches inside the discrete updates of the
/// touchdown (with the stick breaking) and of the lift-off.
#[test]
fn valve_switches_without_delay_inside_contact_events_leave_consistent_modes() {
    let snapshots = replay(10_000, starter(no_valve_delay(), dropped(Timing::Touchdown), 0.8));
    assert!(assert_consistent("zero delay, touchdown timing", &snapshots, None) >= 2);
    supply_opens_at_touchdown(&snapshots, 2);
}

/// Stroke timing with the trigger stroke passed before touchdown (the leg stuck at 0.13 m in
/// flight, control 0.15 m, clamped to 0.145 m): ground, friction and stroke trigger at one
/// instant, and the valve opens then (zero delay).
#[test]
fn a_trigger_stroke_passed_at_touchdown_fires_with_it() {
    let params = no_valve_delay();
    let passed = RunOptions {
        initial_stroke_m: Some(0.13),
        ..dropped(Timing::Stroke)
    };
    let trigger = params.control_stroke_max_m;
    let snapshots = replay(10_000, starter(params, passed, 0.15));
    assert!(assert_consistent("trigger passed at touchdown", &snapshots, Some(trigger)) >= 3);
    let (_, after) = supply_opens_at_touchdown(&snapshots, 3);
    assert!(after.stroke < trigger);
}

/// A robot whose foot reaches the ground as its body reaches the bottom stop: the motion is
/// set so that both contacts close within one event-time tolerance (1e-12 s), scanned over
/// stroke offsets of 2e-14 m around the coincidence (which guard's root is refined closest
/// to its crossing decides whether both fire at one instant or 1e-13 s apart).
#[test]
fn touchdown_and_bottom_stop_at_one_instant_leave_consistent_modes() {
    let params = Params::default();
    let offset = params.body_cog_offset_m;
    let start = |stroke0: f64| {
        let params = params.clone();
        move |n| {
            let options = RunOptions {
                timing: Timing::Closed,
                initial_foot_height_m: 0.05,
                max_steps_per_hop: n,
                ..RunOptions::default()
            };
            let mut sim = Simulation::new(&params, options).unwrap();
            sim.begin_hop(f64::NAN).unwrap();
            // Foot 1 um up and falling at 1 m/s, body closing on the bottom stop at 0.5 m/s.
            let foot = 1e-6;
            sim.reset_motion([foot, -1.0, foot + offset + stroke0, -1.5])
                .unwrap();
            sim
        }
    };
    // Calibrate: the stroke at the touchdown of a first guess, shifted so that the stop's
    // penetration there is its slack (1e-12 m), where its guard crosses zero.
    let guess = 0.5e-6;
    let snapshots = replay(20, start(guess));
    let (_, at) = touchdown(&snapshots);
    let stroke0 = guess - at.stroke - 1e-12;
    let mut together = 0;
    for k in -8..=8 {
        let snapshots = replay(20, start(stroke0 + k as f64 * 2e-14));
        assert_consistent("touchdown on the bottom stop", &snapshots, None);
        let (before, after) = touchdown(&snapshots);
        assert!(!before.modes.bottom_stop);
        if after.modes.bottom_stop {
            together += 1;
            assert!(after.events - before.events >= 2);
        }
    }
    assert!(
        together > 0,
        "no scanned robot closed both contacts at one instant"
    );
}

/// Contact-period bound (docs/solver.md, Events, rule 1): the guards are sampled at 4 points of
/// each step, and the step is bounded so that their spacing stays below half of the shortest
/// contact half-period: h <= 4 * (T_half / 2) = 2 T_half, T_half = pi sqrt(m / K) with the leg
/// mass on the ground and the reduced mass on the stops (and h <= max_step_s).
fn contact_step_bound(params: &Params, options: &RunOptions) -> f64 {
    const SAMPLES: f64 = 4.0;
    let pi = std::f64::consts::PI;
    let (leg, body) = (params.leg_mass_kg, params.body_mass_kg);
    let reduced = leg * body / (leg + body);
    let ground = pi * (leg / params.ground_stiffness_n_m).sqrt();
    let stops = pi * (reduced / params.stop_stiffness_n_m).sqrt();
    options.max_step_s.min(SAMPLES * 0.5 * ground.min(stops))
}

/// Every step from a trajectory point that `selected` picks (`where_` says which, in messages;
/// a step, or the part of it up to an event) is within the contact-period bound; returns how many
/// were checked and how many came within 10 % of it (the bound, not the accuracy, limited those).
fn assert_steps_bounded(
    name: &str,
    params: &Params,
    options: RunOptions,
    hops: usize,
    where_: &str,
    selected: impl Fn(&hopper_core::sim::Trajectory, usize) -> bool,
) -> (usize, usize) {
    let bound = contact_step_bound(params, &options);
    let run = simulate(
        params,
        RunOptions {
            record: true,
            ..options
        },
        hops,
        &[0.14],
    )
    .unwrap();
    let trajectory = run.trajectory.unwrap();
    let (mut checked, mut at_bound) = (0, 0);
    for i in 1..trajectory.len() {
        if !selected(&trajectory, i - 1) {
            continue;
        }
        let (t0, t1) = (trajectory.time_s[i - 1], trajectory.time_s[i]);
        // The times are sums of steps: allow their rounding.
        assert!(
            t1 - t0 <= bound + 4.0 * f64::EPSILON * t1.max(1.0),
            "{name}: a step of {} s {where_} at t = {t0} s, above the bound {bound} s",
            t1 - t0
        );
        checked += 1;
        if t1 - t0 > 0.9 * bound {
            at_bound += 1;
        }
    }
    (checked, at_bound)
}

/// Every step taken with the ground contact closed is within the bound; returns how many came
/// within 10 % of it.
fn assert_contact_steps_bounded(name: &str, params: &Params, options: RunOptions, hops: usize) -> usize {
    let in_contact = |t: &hopper_core::sim::Trajectory, i: usize| t.ground_contact[i];
    assert_steps_bounded(name, params, options, hops, "in ground contact", in_contact).1
}

#[test]
fn steps_in_ground_contact_respect_the_contact_period_bound() {
    // A stiff ground (1e6 N/m: half-period 3.1 ms, under the stops' 7.5 ms) carrying the robot
    // at rest: at rtol 1e-3 the accuracy would allow steps of max_step_s (50 ms).
    let stiff = Params {
        ground_stiffness_n_m: 1e6,
        ..Params::default()
    };
    let standing = RunOptions {
        timing: Timing::Closed,
        rtol: 1e-3,
        hop_timeout_s: 0.5,
        ..RunOptions::default()
    };
    let n = assert_contact_steps_bounded("standing on a stiff ground", &stiff, standing, 1);
    assert!(
        n >= 50,
        "only {n} steps reached the bound: it is not what limits them"
    );

    // Hopping and drops at rtol 1e-3: the stops' half-period sets the bound in the stance.
    let loose = RunOptions {
        rtol: 1e-3,
        initial_foot_height_m: 0.05,
        ..RunOptions::default()
    };
    let params = Params::default();
    let n = assert_contact_steps_bounded("hopping", &params, loose.clone(), 5);
    assert!(n >= 3, "only {n} stance steps reached the bound");
    let dropped = RunOptions {
        timing: Timing::Closed,
        initial_foot_height_m: 0.3,
        hop_timeout_s: 1.0,
        ..loose.clone()
    };
    let n = assert_contact_steps_bounded("drop", &params, dropped, 5);
    assert!(n >= 10, "only {n} contact steps reached the bound");
    // The stiff ground in hopping: the accuracy limits the stance steps, the bound must hold.
    assert_contact_steps_bounded("hopping on a stiff ground", &stiff, loose, 5);
}

#[test]
fn airborne_steps_against_the_top_stop_respect_the_contact_period_bound() {
    // In flight the bound is lifted only while leg and body stick together (the stroke frozen);
    // a leg sliding on the top stop after lift-off (its ring) must keep it, or a release and a
    // re-closing of the stop could fall between two guard samples. Stiff stops (half-period
    // 2.4 ms) and Rodas5P, whose accuracy alone would allow longer steps there.
    let params = Params {
        stop_stiffness_n_m: 1e6,
        ..Params::default()
    };
    let options = RunOptions {
        rtol: 1e-3,
        method: hopper_core::solver::MethodChoice::Rodas5P,
        initial_foot_height_m: 0.05,
        ..RunOptions::default()
    };
    let stroke_m = params.stroke_m;
    let sliding_on_the_top_stop = |t: &hopper_core::sim::Trajectory, i: usize| {
        let y = t.state[i];
        // Stuck, the two velocities agree to rounding (an ulp or so), not bit for bit.
        !t.ground_contact[i] && (y[BODY_V] - y[FOOT_V]).abs() > 1e-9 && t.stroke_m[i] > stroke_m
    };
    let where_ = "in flight against the top stop";
    let (checked, at_bound) =
        assert_steps_bounded("hopping", &params, options, 5, where_, sliding_on_the_top_stop);
    assert!(
        checked >= 20,
        "only {checked} airborne steps against the top stop"
    );
    assert!(
        at_bound >= 3,
        "only {at_bound} of them reached the bound: it is not what limits them"
    );
}

/// Stick holds, observed through the modes: after every step taken in stick (the modes at its
/// start), the stroke is the one at its start to 1e-12 m and the relative velocity is exactly
/// zero. Also checks the premise of the trajectory test below: two consecutive restart points
/// with exactly zero relative velocity are a step taken in stick. Returns the time in stick.
fn assert_stick_holds(name: &str, snapshots: &[Snapshot]) -> f64 {
    let mut stuck = 0.0;
    for w in snapshots.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        if a.modes.friction == Friction::Stick {
            stuck += b.t - a.t;
            assert!(
                (b.stroke - a.stroke).abs() <= 1e-12,
                "{name}: the stroke moved by {:e} m in stick from t = {} s to {} s",
                b.stroke - a.stroke,
                a.t,
                b.t
            );
            assert_eq!(a.relative_velocity(), 0.0, "{name}: stuck at t = {} s", a.t);
            assert_eq!(b.relative_velocity(), 0.0, "{name}: stuck until t = {} s", b.t);
        } else if a.relative_velocity() == 0.0 {
            assert_ne!(
                b.relative_velocity(),
                0.0,
                "{name}: sliding ({:?}) from t = {} s at zero relative velocity",
                a.modes.friction,
                a.t
            );
        }
    }
    stuck
}

#[test]
fn the_stroke_is_frozen_while_leg_and_body_stick() {
    // Stuck in the flight after the release, and again after the lift-off (zero valve delay:
    // the exhaust runs down while the robot rises, the leg sticks on the top stop).
    for (name, options, control) in [
        ("release, stroke timing", dropped(Timing::Stroke), 0.14),
        ("release, touchdown timing", dropped(Timing::Touchdown), 0.8),
    ] {
        let snapshots = replay(10_000, starter(no_valve_delay(), options, control));
        let stuck = assert_stick_holds(name, &snapshots);
        let (before, _) = touchdown(&snapshots);
        assert!(stuck > 0.9 * before.t, "{name}: {stuck} s in stick");
        let after_liftoff = snapshots
            .windows(2)
            .filter(|w| !w[0].modes.ground && w[0].t > before.t && w[0].modes.friction == Friction::Stick)
            .count();
        assert!(after_liftoff > 0, "{name}: no stick after the lift-off");
    }
}

/// The same over many hops from the recorded trajectory, which has no friction mode: a stick
/// interval is two consecutive points with exactly zero relative velocity (stick makes the
/// velocities equal and keeps them so, bit for bit; a slip that starts from zero relative
/// velocity leaves it at once, which the test above checks).
#[test]
fn the_recorded_stroke_is_constant_between_points_at_zero_relative_velocity() {
    let params = Params::default();
    for (timing, control) in [(Timing::Stroke, 0.14), (Timing::Touchdown, 0.8)] {
        let options = RunOptions {
            timing,
            initial_foot_height_m: 0.05,
            record: true,
            ..RunOptions::default()
        };
        let run = simulate(&params, options, 12, &[control]).unwrap();
        assert_eq!(run.status, RunStatus::Completed);
        let trajectory = run.trajectory.unwrap();
        let relative = |i: usize| trajectory.state[i][BODY_V] - trajectory.state[i][FOOT_V];
        let (mut stuck, mut intervals, mut in_flight) = (0.0, 0, 0);
        for i in 1..trajectory.len() {
            if relative(i - 1) != 0.0 || relative(i) != 0.0 {
                continue;
            }
            let moved = trajectory.stroke_m[i] - trajectory.stroke_m[i - 1];
            assert!(
                moved.abs() <= 1e-12,
                "{timing:?}: the stroke moved by {moved:e} m in stick, t = {} to {} s",
                trajectory.time_s[i - 1],
                trajectory.time_s[i]
            );
            stuck += trajectory.time_s[i] - trajectory.time_s[i - 1];
            intervals += 1;
            if trajectory.state[i - 1][FOOT_Y] > 0.0 && trajectory.time_s[i - 1] > 0.2 {
                in_flight += 1;
            }
        }
        assert!(
            stuck > 0.05 && intervals > 20,
            "{timing:?}: {intervals} points, {stuck} s"
        );
        assert!(in_flight > 0, "{timing:?}: no stick in a later flight");
    }
}
