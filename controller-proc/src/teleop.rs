//! Driving by hand (`docs/teleop.md`): the operators' twists turned into a reference
//! for Pc, so RMAC + AFC track a twist exactly as they track a plan.
//!
//! A twist `(v, ω)` is the body velocity of P0 an operator asks for. It is never handed
//! to the wheels: it is a *target* for a reference generator ([`TwistProfile`]) that
//! moves a reference pose of P0 with a speed `v` and a yaw rate `ω` that approach the
//! target within the planner's limits (the layout's `[planner]`, published in its
//! scene): `|v| ≤ v_max`, `|a| ≤ a_max`, `|ȧ| ≤ j_max`, each wheel `≤ wheel_speed_max`,
//! `|v ω| ≤ a_lat_max`, and in place `|ω̇| ≤ a_max / b`, `|ω̈| ≤ j_max / b`, the
//! planner's own in-place limits. Pc's reference follows from P0's (`model.md`:
//! `Pc = P0 + d (cos φ, sin φ)` and its derivatives), so the reference satisfies the
//! nonholonomic constraint exactly, like a planned one.
//!
//! # Rules
//! - **Clipping**: a twist past the limits is clipped into them (`v` to `±v_max` and to
//!   the wheels' limit, then `ω` to what the wheels and the lateral limit leave) and
//!   counted; a twist with a value that is not finite is refused and counted.
//! - **Timeout**: a twist is valid for `timeout` (s of scenario time) after the cycle
//!   that read it. Then the target is zero, and the reference decelerates to rest
//!   within the limits. That is not a safe stop and not a latch: the next twist drives
//!   on. Each lapse is counted once.
//! - **One cycle**: a twist read at a wake-up changes the target of that cycle, whose
//!   command already carries the changed acceleration (by at most `j_max · dt`).
//! - **The guard** ([`guard`]) scales the target down so that the robot stops short of
//!   the layout's obstacles, with the exact footprint.

pub mod guard;
pub mod hold;

use guard::{Guard, GuardVerdict};
use shared_types::messages::{
    GUARD_CLEAR, GUARD_OFF, GUARD_SLOWING, GUARD_STOPPED, SceneHeader, SceneSegment, TwistCommand,
};
use shared_types::params::WmrParams;
use shared_types::trajectory::RefSample;

/// How long a twist stays valid by default (s): `[teleop] timeout_ms = 500`.
pub const DEFAULT_TWIST_TIMEOUT: f64 = 0.5;

/// Largest gap (s) one step of the profile bridges (samples missed): beyond, the
/// reference moves on by this much only.
const MAX_STEP: f64 = 0.05;

/// How close a plan's start must be to the twists' reference at rest for the plan to
/// take over (m, rad).
const HANDOVER_TOLERANCE: f64 = 1e-3;

/// The teleop settings (`[teleop]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TeleopConfig {
    /// How long a twist stays valid after the cycle that read it (s of scenario time).
    pub timeout: f64,
    /// Whether the collision guard runs.
    pub guard: bool,
}

impl Default for TeleopConfig {
    fn default() -> Self {
        Self {
            timeout: DEFAULT_TWIST_TIMEOUT,
            guard: true,
        }
    }
}

/// Cycles after a hand-over (plan → twists, twists → plan) over which the commanded
/// torque's steps are measured (`TeleopCounters::switch_torque_step_nm`).
pub const SWITCH_WINDOW: u32 = 50;

/// What teleop counted over a run: the controller report's `teleop`, counted in place.
pub use shared_types::reports::TeleopReport as TeleopCounters;

/// Something teleop did, at scenario time `t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TeleopEvent {
    /// Twists took over the reference (from the plan, or from rest after an e-stop's
    /// release), the first from source `source` (`TWIST_SOURCE_*`).
    Started {
        /// Scenario time (s).
        t: f64,
        /// The first twist's source.
        source: u32,
        /// The pose of Pc the reference took over at.
        pose: [f64; 3],
    },
    /// A plan took over from the twists.
    Ended {
        /// Scenario time (s).
        t: f64,
    },
    /// No fresh twist within the timeout: the reference decelerates to rest.
    Timeout {
        /// Scenario time (s).
        t: f64,
    },
    /// The guard changed state (`GUARD_*`) with the free distance `free` along the
    /// path at P0's reference pose `pose`.
    Guard {
        /// Scenario time (s).
        t: f64,
        /// `GUARD_CLEAR`, `GUARD_SLOWING` or `GUARD_STOPPED`.
        state: u32,
        /// Free distance (m, rad in place).
        free: f64,
        /// Reference pose of P0.
        pose: [f64; 3],
    },
    /// A plan came that did not start where the twists' reference stood at rest.
    PlanRefused {
        /// Scenario time (s).
        t: f64,
    },
}

impl TeleopEvent {
    /// The event at scenario time `t0` at the earliest.
    pub fn not_before(self, t0: f64) -> Self {
        use TeleopEvent::*;
        match self {
            Started { t, source, pose } => Started {
                t: t.max(t0),
                source,
                pose,
            },
            Ended { t } => Ended { t: t.max(t0) },
            Timeout { t } => Timeout { t: t.max(t0) },
            Guard {
                t,
                state,
                free,
                pose,
            } => Guard {
                t: t.max(t0),
                state,
                free,
                pose,
            },
            PlanRefused { t } => PlanRefused { t: t.max(t0) },
        }
    }
}

/// What the cycle core tells teleop about a cycle.
#[derive(Debug, Clone, Copy)]
pub struct TeleopInput<'a> {
    /// Scenario time of the sample.
    pub t: f64,
    /// The plan's reference at `t` (after the follower's switch).
    pub plan: &'a RefSample,
    /// A new plan was adopted this cycle.
    pub adopted: bool,
    /// The measured pose of Pc.
    pub measured: [f64; 3],
    /// The controller tracks this cycle (not held).
    pub tracking: bool,
    /// The controller holds after an e-stop's release: a twist may restart from rest.
    pub released: bool,
}

/// What teleop decided for a cycle.
#[derive(Debug, Clone, Copy)]
pub struct TeleopOutput {
    /// The reference from the twists; none: the plan's.
    pub reference: Option<RefSample>,
    /// Twists restarted from rest after an e-stop's release: the controller starts
    /// afresh, as for a new plan.
    pub restarted: bool,
    /// What happened (at most one of each kind a cycle).
    pub events: [Option<TeleopEvent>; 3],
}

/// Driving by hand, beside the cycle core: the newest twist, the reference generator
/// and the guard. Pure; allocation-free after [`new`](Self::new).
#[derive(Debug, Clone)]
pub struct Teleop {
    cfg: TeleopConfig,
    robot: WmrParams,
    limits: Option<TeleopLimits>,
    guard: Guard,
    /// Some while driven by twists.
    profile: Option<TwistProfile>,
    /// A twist read since the last cycle.
    fresh: Option<TwistCommand>,
    /// The newest twist (clipped) and the scenario time of the cycle that read it.
    newest: [f64; 2],
    newest_t: f64,
    timed_out: bool,
    last_t: f64,
    target: [f64; 2],
    guard_state: u32,
    counters: TeleopCounters,
    /// The plan's reference of the last cycle: a twist takes over from it, and the
    /// cycle that reads the twist steps on by one period, as the plan would have.
    prev_plan: Option<RefSample>,
}

impl Teleop {
    /// Teleop for `robot` under `cfg`, with no scene yet (twists are ignored until one
    /// comes: the limits and the guard's layout are in it).
    pub fn new(cfg: TeleopConfig, robot: &WmrParams) -> Self {
        Self {
            cfg,
            robot: *robot,
            limits: None,
            guard: Guard::new(robot),
            profile: None,
            fresh: None,
            newest: [0.0; 2],
            newest_t: 0.0,
            timed_out: true,
            last_t: 0.0,
            target: [0.0; 2],
            guard_state: GUARD_OFF,
            counters: TeleopCounters::default(),
            prev_plan: None,
        }
    }

    /// Takes the layout's scene: the limits and the edges the guard keeps clear of.
    /// A scene with limits that are not all > 0 is not taken.
    pub fn set_scene(&mut self, header: &SceneHeader, segments: &[SceneSegment]) -> bool {
        let limits = TeleopLimits::new(header, &self.robot);
        if !(limits.valid() && header.clearance.is_finite() && header.clearance >= 0.0) {
            return false;
        }
        self.limits = Some(limits);
        self.guard.set_scene(header, segments);
        true
    }

    /// The limits, once a scene has come.
    pub fn limits(&self) -> Option<&TeleopLimits> {
        self.limits.as_ref()
    }

    /// The guard (its footprint and the scene's edges).
    pub fn guard(&self) -> &Guard {
        &self.guard
    }

    /// The counters so far.
    pub fn counters(&self) -> &TeleopCounters {
        &self.counters
    }

    /// Whether twists drive the reference.
    pub fn active(&self) -> bool {
        self.profile.is_some()
    }

    /// Status fields: `[v, ω]` of the reference, the target, and the guard's state.
    pub fn status(&self) -> ([f64; 2], [f64; 2], u32) {
        match &self.profile {
            Some(p) => (p.twist(), self.target, self.guard_state),
            None => ([0.0; 2], [0.0; 2], GUARD_OFF),
        }
    }

    /// A commanded torque step `step` (N m) of a cycle within [`SWITCH_WINDOW`] of a
    /// hand-over.
    pub fn note_switch_step(&mut self, step: f64) {
        self.counters.switch_torque_step_nm = self.counters.switch_torque_step_nm.max(step);
    }

    /// A twist read at a wake-up: it counts from the next cycle. One with a value that
    /// is not finite is refused (and counted).
    pub fn offer(&mut self, twist: TwistCommand) {
        if twist.v.is_finite() && twist.omega.is_finite() {
            self.fresh = Some(twist);
        } else {
            self.counters.refused += 1;
        }
    }

    /// One cycle: takes the twist read since the last one, hands over to or from a
    /// plan, and steps the reference.
    pub fn cycle(&mut self, i: &TeleopInput<'_>) -> TeleopOutput {
        let mut out = TeleopOutput {
            reference: None,
            restarted: false,
            events: [None; 3],
        };
        let dt = (i.t - self.last_t).clamp(0.0, MAX_STEP);
        self.last_t = i.t;
        if let Some(tw) = self.fresh.take() {
            self.take(&tw, i, dt, &mut out);
        }
        let Some(mut profile) = self.profile else {
            self.prev_plan = Some(*i.plan);
            return out;
        };
        if i.adopted {
            let start = i.plan.pose;
            let here = profile.sample(i.t).pose;
            let turn = shared_types::model::wrap_angle(start[2] - here[2]);
            let close = (start[0] - here[0]).abs() <= HANDOVER_TOLERANCE
                && (start[1] - here[1]).abs() <= HANDOVER_TOLERANCE
                && turn.abs() <= HANDOVER_TOLERANCE;
            if close && profile.at_rest_now() {
                self.profile = None;
                self.guard_state = GUARD_OFF;
                out.events[0] = Some(TeleopEvent::Ended { t: i.t });
                return out;
            }
            self.counters.plans_refused += 1;
            out.events[0] = Some(TeleopEvent::PlanRefused { t: i.t });
        }
        #[allow(clippy::expect_used)]
        let limits = self.limits.expect("teleop starts only with a scene");
        let fresh = i.t - self.newest_t <= self.cfg.timeout + 1e-9;
        if !fresh && !self.timed_out {
            self.timed_out = true;
            self.counters.timeouts += 1;
            out.events[1] = Some(TeleopEvent::Timeout { t: i.t });
        }
        let wanted = if fresh && i.tracking {
            self.newest
        } else {
            [0.0; 2]
        };
        let verdict = if self.cfg.guard && i.tracking {
            self.guard.check(profile.pose(), wanted, &limits)
        } else {
            GuardVerdict {
                twist: wanted,
                scale: 1.0,
                state: if self.cfg.guard {
                    GUARD_CLEAR
                } else {
                    GUARD_OFF
                },
                free: f64::INFINITY,
            }
        };
        if verdict.state != self.guard_state {
            match verdict.state {
                GUARD_SLOWING if self.guard_state == GUARD_CLEAR => self.counters.guard_slowed += 1,
                GUARD_STOPPED => self.counters.guard_stopped += 1,
                _ => {}
            }
            if self.guard_state != GUARD_OFF || verdict.state != GUARD_CLEAR {
                out.events[2] = Some(TeleopEvent::Guard {
                    t: i.t,
                    state: verdict.state,
                    free: verdict.free,
                    pose: profile.pose(),
                });
            }
            self.guard_state = verdict.state;
        }
        self.target = verdict.twist;
        profile.step(verdict.twist, &limits, dt);
        self.profile = Some(profile);
        self.counters.cycles += 1;
        out.reference = Some(profile.sample(i.t));
        out
    }

    /// A twist read: clipped and kept, taking over the reference if the robot may be
    /// driven.
    fn take(&mut self, tw: &TwistCommand, i: &TeleopInput<'_>, dt: f64, out: &mut TeleopOutput) {
        self.counters.twists += 1;
        let Some(limits) = self.limits else {
            self.counters.ignored += 1;
            return;
        };
        if !(i.tracking || i.released) {
            self.counters.ignored += 1;
            return;
        }
        let (twist, clipped) = limits.clip(tw.v, tw.omega);
        self.counters.clipped += u64::from(clipped);
        if self.profile.is_none() || i.released {
            let d = self.robot.cg_offset;
            let profile = if i.released {
                out.restarted = true;
                TwistProfile::at_rest(i.measured, d)
            } else {
                match self.prev_plan {
                    // The plan's state a period ago; this cycle steps it on.
                    Some(prev) if dt > 0.0 => TwistProfile::continuing(&prev, d),
                    _ => {
                        let mut p = TwistProfile::continuing(i.plan, d);
                        // Already at this cycle's time: the step below must not move it.
                        p.hold_once = true;
                        p
                    }
                }
            };
            self.profile = Some(profile);
            self.guard_state = if self.cfg.guard {
                GUARD_CLEAR
            } else {
                GUARD_OFF
            };
            out.events[0] = Some(TeleopEvent::Started {
                t: i.t,
                source: tw.source,
                pose: profile.sample(i.t).pose,
            });
        }
        self.newest = twist;
        self.newest_t = i.t;
        self.timed_out = false;
    }
}

/// The kinematic limits of the twists' reference: the planner's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TeleopLimits {
    /// Speed of P0 (m/s).
    pub v_max: f64,
    /// Tangential acceleration of P0 (m/s²).
    pub a_max: f64,
    /// Jerk of P0 (m/s³).
    pub j_max: f64,
    /// Speed of each wheel (rad/s).
    pub wheel_speed_max: f64,
    /// Lateral acceleration `|v ω|` of P0 (m/s²).
    pub a_lat_max: f64,
    /// Wheel radius r (m).
    pub wheel_radius: f64,
    /// Half-track b (m).
    pub half_track: f64,
}

impl TeleopLimits {
    /// The limits of a layout's scene for a robot.
    pub fn new(scene: &SceneHeader, robot: &WmrParams) -> Self {
        Self {
            v_max: scene.v_max,
            a_max: scene.a_max,
            j_max: scene.j_max,
            wheel_speed_max: scene.wheel_speed_max,
            a_lat_max: scene.a_lat_max,
            wheel_radius: robot.wheel_radius,
            half_track: robot.half_track,
        }
    }

    /// Whether every limit is a finite value > 0.
    pub fn valid(&self) -> bool {
        [
            self.v_max,
            self.a_max,
            self.j_max,
            self.wheel_speed_max,
            self.a_lat_max,
            self.wheel_radius,
            self.half_track,
        ]
        .iter()
        .all(|v| v.is_finite() && *v > 0.0)
    }

    /// Largest speed of a wheel's rim `r · wheel_speed_max` (m/s).
    fn rim(&self) -> f64 {
        self.wheel_radius * self.wheel_speed_max
    }

    /// Largest yaw rate at forward speed `v` (rad/s): what the wheels and the lateral
    /// limit leave.
    pub fn omega_limit(&self, v: f64) -> f64 {
        let wheels = ((self.rim() - v.abs()) / self.half_track).max(0.0);
        if v.abs() > 0.0 {
            wheels.min(self.a_lat_max / v.abs())
        } else {
            wheels
        }
    }

    /// Largest forward speed at yaw rate `w` (m/s).
    pub fn v_limit(&self, w: f64) -> f64 {
        let wheels = (self.rim() - self.half_track * w.abs()).max(0.0);
        let lateral = if w.abs() > 0.0 {
            self.a_lat_max / w.abs()
        } else {
            f64::INFINITY
        };
        self.v_max.min(wheels).min(lateral)
    }

    /// Angular acceleration limit (rad/s²): `a_max / b`, as a turn in place.
    pub fn alpha_max(&self) -> f64 {
        self.a_max / self.half_track
    }

    /// Angular jerk limit (rad/s³): `j_max / b`.
    pub fn alpha_jerk(&self) -> f64 {
        self.j_max / self.half_track
    }

    /// Bound on `|dτ/dt|` of either wheel (N m/s) for a reference these limits keep
    /// (`planner_proc::timing::torque_rate_bound`'s argument with the twists' own
    /// bounds): the wheels' `θ̈ = (a ± b ω̇)/r` change at most by
    /// `(j_max ± b · j_max / b)/r`, so `M̄ θ̈` by `2 M̄11 j_max / r`, and the Coriolis
    /// term `C ω θ̇` by `C w_max (|ω̇| + 2 a_max / b)` with `|ω̇| ≤ a_max / b`. Between
    /// two cycles the commanded torque of a tracked twist changes by at most this times
    /// `dt`: no step at a switch from a plan, a timeout or the guard.
    pub fn torque_rate_bound(&self, robot: &WmrParams) -> f64 {
        let model = shared_types::model::Derived::new(robot);
        let m11 = model.mbar[(0, 0)];
        2.0 * m11 * self.j_max / self.wheel_radius
            + model.coriolis.abs() * self.wheel_speed_max * 3.0 * self.a_max / self.half_track
    }

    /// `(v, ω)` clipped into the limits, and whether anything was clipped.
    pub fn clip(&self, v: f64, w: f64) -> ([f64; 2], bool) {
        let vc = v.clamp(-self.v_max.min(self.rim()), self.v_max.min(self.rim()));
        let wl = self.omega_limit(vc);
        let wc = w.clamp(-wl, wl);
        ([vc, wc], vc != v || wc != w)
    }

    /// A conservative stopping distance (m) from speed `v` (m/s, ≥ 0) with tangential
    /// acceleration `a`: the acceleration first ramps to `−a_max` at `j_max` (during
    /// which the speed may still grow by `a² / 2 j_max`), then brakes at `a_max`.
    pub fn stop_distance(&self, v: f64, a: f64) -> f64 {
        let a = a.max(0.0);
        let ramp = (a + self.a_max) / self.j_max;
        let peak = v.abs() + a * a / (2.0 * self.j_max);
        peak * ramp + peak * peak / (2.0 * self.a_max)
    }

    /// The largest speed (m/s) that stops within `distance` (m) by
    /// [`stop_distance`](Self::stop_distance) from full acceleration: the braking
    /// curve the guard scales the twist by.
    pub fn speed_to_stop_within(&self, distance: f64) -> f64 {
        if distance <= 0.0 {
            return 0.0;
        }
        let ramp = 2.0 * self.a_max / self.j_max;
        let peak = self.a_max * (-ramp + (ramp * ramp + 2.0 * distance / self.a_max).sqrt());
        (peak - self.a_max * self.a_max / (2.0 * self.j_max)).max(0.0)
    }

    /// A conservative stopping angle (rad) from yaw rate `w` with angular acceleration
    /// `alpha`, as [`stop_distance`](Self::stop_distance) with the in-place limits.
    pub fn stop_angle(&self, w: f64, alpha: f64) -> f64 {
        let (am, jm) = (self.alpha_max(), self.alpha_jerk());
        let alpha = alpha.max(0.0);
        let ramp = (alpha + am) / jm;
        let peak = w.abs() + alpha * alpha / (2.0 * jm);
        peak * ramp + peak * peak / (2.0 * am)
    }

    /// The largest yaw rate (rad/s) that stops within `angle` (rad).
    pub fn rate_to_stop_within(&self, angle: f64) -> f64 {
        if angle <= 0.0 {
            return 0.0;
        }
        let (am, jm) = (self.alpha_max(), self.alpha_jerk());
        let ramp = 2.0 * am / jm;
        let peak = am * (-ramp + (ramp * ramp + 2.0 * angle / am).sqrt());
        (peak - am * am / (2.0 * jm)).max(0.0)
    }
}

/// One axis of the reference (speed or yaw rate): its value and its rate.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Axis {
    x: f64,
    rate: f64,
}

impl Axis {
    /// One period `dt` towards `target` with `|rate| ≤ max` and `|rate'| ≤ jerk`: the
    /// rate heads for the braking curve `sign(e) min(max, √(2 jerk |e|))` of the
    /// remaining error `e`, which lands on the target with the rate at zero.
    fn approach(&mut self, target: f64, max: f64, jerk: f64, dt: f64) {
        let e = target - self.x;
        let step = jerk * dt;
        if e.abs() <= step * dt && self.rate.abs() <= step {
            // Within one cycle of the target, at rest in rate: land on it.
            self.x = target;
            self.rate = 0.0;
            return;
        }
        let wanted = e.signum() * max.min((2.0 * jerk * e.abs()).sqrt());
        let rate = self.rate + (wanted - self.rate).clamp(-step, step);
        self.x += 0.5 * (self.rate + rate) * dt;
        self.rate = rate;
    }
}

/// The reference generator of the twists: a pose of P0 moving with a speed and a yaw
/// rate that approach a target within [`TeleopLimits`]. Pure, allocation-free.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TwistProfile {
    /// Pose of P0 `[x, y, φ]` (m, m, rad; φ continuous).
    pose: [f64; 3],
    v: Axis,
    w: Axis,
    /// P0 → Pc distance d (m).
    d: f64,
    /// The next step keeps the state (it already stands at that step's time).
    hold_once: bool,
}

impl TwistProfile {
    /// A profile that continues `r` (a reference for Pc): the same pose, velocity and
    /// acceleration, so the switch from a plan to twists is bumpless.
    pub fn continuing(r: &RefSample, d: f64) -> Self {
        let (s, c) = r.pose[2].sin_cos();
        let (w, alpha) = (r.vel[2], r.acc[2]);
        // Pc = P0 + d (cos φ, sin φ): ẋc cos φ + ẏc sin φ = v, and
        // ẍc cos φ + ÿc sin φ = a − d ω².
        let v = r.vel[0] * c + r.vel[1] * s;
        let a = r.acc[0] * c + r.acc[1] * s + d * w * w;
        Self {
            pose: [r.pose[0] - d * c, r.pose[1] - d * s, r.pose[2]],
            v: Axis { x: v, rate: a },
            w: Axis { x: w, rate: alpha },
            d,
            hold_once: false,
        }
    }

    /// A profile at rest with Pc at `pc` (the robot where it stands).
    pub fn at_rest(pc: [f64; 3], d: f64) -> Self {
        let (s, c) = pc[2].sin_cos();
        Self {
            pose: [pc[0] - d * c, pc[1] - d * s, pc[2]],
            v: Axis::default(),
            w: Axis::default(),
            d,
            hold_once: false,
        }
    }

    /// Pose of P0 `[x, y, φ]`.
    pub fn pose(&self) -> [f64; 3] {
        self.pose
    }

    /// Body twist `[v, ω]` of P0 (m/s, rad/s).
    pub fn twist(&self) -> [f64; 2] {
        [self.v.x, self.w.x]
    }

    /// Rates `[a, α]` of the twist (m/s², rad/s²).
    pub fn rates(&self) -> [f64; 2] {
        [self.v.rate, self.w.rate]
    }

    /// Whether it is at rest: speed, yaw rate and their rates all zero.
    pub fn at_rest_now(&self) -> bool {
        self.v == Axis::default() && self.w == Axis::default()
    }

    /// Advances by `dt` towards the twist `target` (already within the limits), each
    /// axis within its limits, the targets narrowed to what the other axis's present
    /// value leaves (so the wheels and the lateral limit hold while both change).
    pub fn step(&mut self, target: [f64; 2], limits: &TeleopLimits, dt: f64) {
        if std::mem::take(&mut self.hold_once) {
            return;
        }
        let vl = limits.v_limit(self.w.x);
        let wl = limits.omega_limit(self.v.x);
        let (v0, w0) = (self.v.x, self.w.x);
        self.v
            .approach(target[0].clamp(-vl, vl), limits.a_max, limits.j_max, dt);
        self.w.approach(
            target[1].clamp(-wl, wl),
            limits.alpha_max(),
            limits.alpha_jerk(),
            dt,
        );
        // The pose over the period, on the arc of the mean speed and yaw rate.
        let (v, w) = (0.5 * (v0 + self.v.x), 0.5 * (w0 + self.w.x));
        let mid = self.pose[2] + 0.5 * w * dt;
        self.pose[0] += v * mid.cos() * dt;
        self.pose[1] += v * mid.sin() * dt;
        self.pose[2] += w * dt;
    }

    /// The reference for Pc at time `t`: P0's pose and twist carried to Pc,
    /// `Pc = P0 + d (cos φ, sin φ)`, with its velocity and acceleration.
    pub fn sample(&self, t: f64) -> RefSample {
        let [x, y, phi] = self.pose;
        let (s, c) = phi.sin_cos();
        let (v, a, w, alpha, d) = (self.v.x, self.v.rate, self.w.x, self.w.rate, self.d);
        RefSample {
            t,
            pose: [x + d * c, y + d * s, phi],
            vel: [v * c - d * w * s, v * s + d * w * c, w],
            acc: [
                a * c - v * w * s - d * alpha * s - d * w * w * c,
                a * s + v * w * c + d * alpha * c - d * w * w * s,
                alpha,
            ],
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// The planner's default limits for the default robot.
    pub(crate) fn limits() -> TeleopLimits {
        TeleopLimits {
            v_max: 0.5,
            a_max: 0.3,
            j_max: 1.0,
            wheel_speed_max: 5.0,
            a_lat_max: 0.3,
            wheel_radius: 0.15,
            half_track: 0.75,
        }
    }

    #[test]
    fn a_twist_is_clipped_into_the_wheels_and_lateral_limits() {
        let l = limits();
        assert_eq!(l.clip(0.3, 0.1), ([0.3, 0.1], false));
        let ([v, w], clipped) = l.clip(2.0, 5.0);
        assert!(clipped);
        assert_eq!(v, 0.5);
        // Wheels: (0.75 − 0.5) / 0.75 = 0.333; lateral: 0.3 / 0.5 = 0.6.
        assert!((w - 1.0 / 3.0).abs() < 1e-12, "{w}");
        let ([v, w], _) = l.clip(-0.2, -9.0);
        assert_eq!(v, -0.2);
        assert!((w + (0.75 - 0.2) / 0.75).abs() < 1e-12);
        // In place: r w_max / b = 1 rad/s.
        assert_eq!(l.clip(0.0, 3.0).0, [0.0, 1.0]);
    }

    #[test]
    fn the_profile_reaches_a_twist_within_the_acceleration_and_jerk_limits_and_stops() {
        let l = limits();
        let dt = 1e-3;
        let mut p = TwistProfile::at_rest([1.0, 2.0, 0.3], 0.1);
        let (mut prev_a, mut t_reached) = (0.0, None);
        for k in 0..6000 {
            p.step([0.3, 0.0], &l, dt);
            let [a, _] = p.rates();
            assert!(a.abs() <= l.a_max + 1e-12);
            assert!((a - prev_a).abs() <= l.j_max * dt + 1e-12, "jerk at {k}");
            prev_a = a;
            if t_reached.is_none() && (p.twist()[0] - 0.3).abs() < 1e-3 {
                t_reached = Some(k as f64 * dt);
            }
        }
        assert_eq!(p.twist(), [0.3, 0.0]);
        // The time-optimal jerk-limited rise to 0.3 m/s: a_max/j + v/a_max = 1.3 s.
        let t = t_reached.unwrap();
        assert!((1.25..1.6).contains(&t), "{t}");
        // Straight along the heading.
        let [x, y, phi] = p.pose();
        assert!(((y - 2.0) - (x - 1.0) * 0.3f64.tan()).abs() < 1e-9);
        assert_eq!(phi, 0.3);
        let x_stop = x;
        for _ in 0..6000 {
            p.step([0.0, 0.0], &l, dt);
        }
        assert!(p.at_rest_now());
        // It stopped within the conservative stopping distance from 0.3 m/s.
        let run = (p.pose()[0] - x_stop) / 0.3f64.cos();
        assert!(run > 0.0 && run <= l.stop_distance(0.3, 0.0), "{run}");
    }

    #[test]
    fn the_wheels_stay_within_their_limit_while_speed_and_turn_trade_places() {
        let l = limits();
        let mut p = TwistProfile::at_rest([0.0, 0.0, 0.0], 0.1);
        for _ in 0..5000 {
            p.step([0.5, 0.0], &l, 1e-3);
        }
        let mut worst: f64 = 0.0;
        for _ in 0..8000 {
            p.step([0.0, 1.0], &l, 1e-3);
            let [v, w] = p.twist();
            worst = worst.max(v.abs() + l.half_track * w.abs());
            assert!((v * w).abs() <= l.a_lat_max + 1e-3, "{v} {w}");
        }
        assert!(worst <= l.rim() + 1e-3, "{worst}");
        assert_eq!(p.twist(), [0.0, 1.0]);
    }

    #[test]
    fn continuing_a_reference_reproduces_its_pose_velocity_and_acceleration() {
        let mut p = TwistProfile::at_rest([0.0, 0.0, 0.0], 0.1);
        for _ in 0..1500 {
            p.step([0.4, 0.3], &limits(), 1e-3);
        }
        let r = p.sample(1.5);
        let q = TwistProfile::continuing(&r, 0.1).sample(1.5);
        for i in 0..3 {
            assert!((r.pose[i] - q.pose[i]).abs() < 1e-12);
            assert!((r.vel[i] - q.vel[i]).abs() < 1e-12);
            assert!((r.acc[i] - q.acc[i]).abs() < 1e-12);
        }
    }

    #[test]
    fn the_braking_curve_inverts_the_stopping_distance_from_full_acceleration() {
        let l = limits();
        for d in [0.2, 0.7, 3.0] {
            let v = l.speed_to_stop_within(d);
            assert!((l.stop_distance(v, l.a_max) - d).abs() < 1e-9, "{d}");
            let w = l.rate_to_stop_within(d);
            assert!((l.stop_angle(w, l.alpha_max()) - d).abs() < 1e-9, "{d}");
        }
        assert_eq!(l.speed_to_stop_within(0.0), 0.0);
        // Too short to stop even from rest at full acceleration: nothing allowed.
        assert_eq!(l.speed_to_stop_within(0.01), 0.0);
    }
}
