//! Time parametrisation of a P0 path and sampling of the Pc reference.
//!
//! Drives: arc length is cut into intervals of about [`PROFILE_DS`]; each node gets a
//! speed bound from v_max, the lateral limit `|κ| v² ≤ a_lat` and the wheel-speed
//! limit `(|v| + b |ω|)/r ≤ w_max` with `ω = κ v`, i.e. `v ≤ r w_max / (1 + b |κ|)`,
//! and, on curvature ramps, the yaw-acceleration bound `|κ'| v² ≤ a_max / b` (the part
//! of `ω̇ = κ' v² + κ a` that the curvature change causes, kept within the turn-in-place
//! limit) and the yaw-jerk bound `|κ''| v³ ≤ j_max / b` (the part of
//! `ω̈ = κ'' v³ + 3 κ' v a + κ j` that the sharpness rate causes, kept within the
//! turn-in-place angular jerk), using the largest |κ|, |κ'| and |κ''| within one
//! interval of the node (so the bounds hold between nodes too). A circular arc of the arcs style has κ' = 0, so its
//! curvature step (0 to ±1/R at its ends) is taken at speed, bounded only by the
//! lateral and wheel-speed limits of the arc's κ: ω = κ v steps there, which is the
//! point of that style. Forward and backward passes then bound `v²` by `2 a_max` per metre,
//! starting and ending at rest. Between nodes the tangential acceleration is constant,
//! so the sampled state is exact.
//! Turns in place: a trapezoidal (or triangular) angular-speed profile with
//! `ω ≤ r w_max / b` (wheel-speed limit at v = 0) and `|ω̇| ≤ a_max / b` (the wheel
//! rims accelerate at most a_max, as they do when driving straight).
//! P0 moves with heading φ along its direction of motion; the reference is for
//! Pc = P0 + d (cos φ, sin φ), with exact derivatives:
//! `ẋc = v cos φ − d ω sin φ`, `ẏc = v sin φ + d ω cos φ`,
//! `ẍc = a cos φ − v ω sin φ − d ω̇ sin φ − d ω² cos φ`,
//! `ÿc = a sin φ + v ω cos φ + d ω̇ cos φ − d ω² sin φ`, with `ω̇ = κ' v² + κ a`.
//! φ is continuous (unwrapped) over the whole trajectory.

use crate::layout::PlannerLimits;
use crate::smooth::{Curve, Piece};
use shared_types::messages::TRAJECTORY_MAX_SAMPLES;
use shared_types::{RefSample, WmrParams};

/// Target spacing of the speed-profile nodes along a drive (m).
pub const PROFILE_DS: f64 = 0.01;

/// The kinematic limits the profile respects.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Speed of P0 (m/s).
    pub v_max: f64,
    /// Tangential acceleration of P0 (m/s²).
    pub a_max: f64,
    /// Lateral acceleration of P0 (m/s²).
    pub a_lat_max: f64,
    /// Speed of each wheel (rad/s).
    pub wheel_speed_max: f64,
    /// Wheel radius r (m).
    pub wheel_radius: f64,
    /// Half-track b (m).
    pub half_track: f64,
    /// Jerk of P0 (m/s³); turns in place keep their angular jerk within `j_max / b`.
    pub j_max: f64,
}

impl Limits {
    /// The limits of a layout's `[planner]` section for a robot.
    pub fn new(p: &PlannerLimits, robot: &WmrParams) -> Self {
        Self {
            v_max: p.v_max,
            a_max: p.a_max,
            a_lat_max: p.a_lat_max,
            wheel_speed_max: p.wheel_speed_max,
            wheel_radius: robot.wheel_radius,
            half_track: robot.half_track,
            j_max: p.j_max,
        }
    }

    /// Averaging window T = 2 a_max / j_max (s): the raw profile's acceleration steps
    /// by at most 2 a_max, so its average over T changes by at most j_max per second.
    pub fn window(&self) -> f64 {
        2.0 * self.a_max / self.j_max
    }

    /// Angular speed limit of a turn in place: `r w_max / b` (rad/s).
    pub fn omega_max(&self) -> f64 {
        self.wheel_radius * self.wheel_speed_max / self.half_track
    }

    /// Angular acceleration limit of a turn in place: `a_max / b` (rad/s²).
    pub fn alpha_max(&self) -> f64 {
        self.a_max / self.half_track
    }

    /// Angular jerk limit: `j_max / b` (rad/s³), what a turn in place keeps to and
    /// what a drive's sharpness rate may cause (`|κ''| v³`).
    pub fn yaw_jerk_max(&self) -> f64 {
        self.j_max / self.half_track
    }

    /// Speed bound on a stretch whose largest |κ| is `kappa`.
    pub fn speed_bound(&self, kappa: f64) -> f64 {
        let k = kappa.abs();
        let mut v = self
            .v_max
            .min(self.wheel_radius * self.wheel_speed_max / (1.0 + self.half_track * k));
        if k > 0.0 {
            v = v.min((self.a_lat_max / k).sqrt());
        }
        v
    }
}

/// Bound on how fast the wheel torques a sampled trajectory asks for may change:
/// `|dτ/dt|` (N m/s, each wheel) of the feedforward torque `τ = M̄ θ̈ + V̄(θ̇)` (the
/// reduced model, `model.md`) along a trajectory of `pieces` sampled by
/// [`sample_pieces`] or [`sample_pieces_from`] with `lim`. Between two samples `dt`
/// apart the torque then changes by at most this times `dt`: it is continuous (κ, κ',
/// the speed and the acceleration are) and piecewise smooth.
///
/// The wheels' `θ̈ = (a ± b ω̇)/r`, so
/// `dτ_r/dt = [(M̄11 + M̄12) j + (M̄11 − M̄12) b ω̈] / r + C (ω̇ θ̇_l + ω θ̈_l)`
/// (τ_l alike), with the tangential jerk `|j| ≤ j_max` (the averaged profile's slope)
/// and `ω̈ = κ'' v³ + 3 κ' v a + κ j` on a drive: `|κ'' v³| ≤ j_max / b` (the speed
/// profile's sharpness-rate bound), `|κ' v| ≤ √(|κ'| a_max / b)` (from its yaw
/// acceleration bound `|κ'| v² ≤ a_max / b`), `|a| ≤ a_max`; a turn in place keeps
/// `|ω̈| ≤ j_max / b`. So `|ω̈| ≤ j_max / b + 3 a_max √(κ'_peak a_max / b) + κ_peak j_max`
/// and `|ω̇| ≤ a_max / b + κ_peak a_max`, with κ_peak and κ'_peak the largest |κ| and
/// |dκ/ds| of the drives; the Coriolis part (C = r² m_c d / (2b)) is at most
/// `C w_max (2 |ω̇| + a_max / b)` with the wheel-speed limit w_max. (With a clothoid
/// pair's linear ramps κ' steps at the joints, ω̇ by Δκ' v², and the torque by
/// `(M̄11 − M̄12) b Δκ' v² / r` within one sample: no bound of this kind holds.)
pub fn torque_rate_bound(pieces: &[Piece], lim: &Limits, robot: &WmrParams) -> f64 {
    let model = shared_types::model::Derived::new(robot);
    let (m11, m12) = (model.mbar[(0, 0)], model.mbar[(0, 1)]);
    let (r, b) = (lim.wheel_radius, lim.half_track);
    let (kappa, _) = peaks(pieces);
    let yaw_accel = lim.alpha_max() + kappa * lim.a_max;
    ((m11 + m12) * lim.j_max + (m11 - m12) * b * yaw_jerk_bound(pieces, lim)) / r
        + model.coriolis.abs() * lim.wheel_speed_max * (2.0 * yaw_accel + lim.a_max / b)
}

/// Bound on `|ω̈|` (rad/s³) along a trajectory of `pieces` sampled with `lim`:
/// `j_max / b + 3 a_max √(κ'_peak a_max / b) + κ_peak j_max` (see
/// [`torque_rate_bound`]); the angular acceleration column changes by at most this
/// times dt between samples.
pub fn yaw_jerk_bound(pieces: &[Piece], lim: &Limits) -> f64 {
    let (kappa, sharp) = peaks(pieces);
    lim.yaw_jerk_max() + 3.0 * lim.a_max * (sharp * lim.alpha_max()).sqrt() + kappa * lim.j_max
}

/// The largest |κ| and |dκ/ds| of the drives.
fn peaks(pieces: &[Piece]) -> (f64, f64) {
    pieces
        .iter()
        .filter_map(|p| p.curve().map(|c| (c.peak_kappa(), c.peak_sharpness())))
        .fold((0.0f64, 0.0f64), |(k, c), (k1, c1)| (k.max(k1), c.max(c1)))
}

/// State of P0 at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct State {
    p: [f64; 2],
    phi: f64,
    v: f64,
    a: f64,
    omega: f64,
    omega_dot: f64,
}

/// One stretch of constant acceleration of a 1-D motion: from `t0`, at `x0` with speed
/// `v0`, accelerating at `a`.
#[derive(Debug, Clone, Copy)]
struct Stretch {
    t0: f64,
    x0: f64,
    v0: f64,
    a: f64,
}

/// A 1-D motion (arc length of a drive, angle of a turn) and its moving average over
/// `window` seconds. The raw motion is time-optimal for its acceleration limit: its
/// acceleration is piecewise constant and steps. Averaged over the last `window`
/// seconds, position, speed and acceleration become `x̄(t) = (1/T) ∫ x over [t−T, t]`
/// (plus an offset), `v̄(t) = (x(t) − x(t−T))/T`, `ā(t) = (v(t) − v(t−T))/T`: the
/// acceleration is continuous and changes at most `(a(t) − a(t−T))/T`, i.e. by
/// `2 a_max / T` per second, and `|ā| ≤ a_max`, `v̄ ≤ v_max` as averages of bounded
/// values. Before `t = 0` the raw motion is `x = u t + a₀ t²/2` (a robot that was
/// already moving; `u = a₀ = 0` from rest), after its end it rests at `x_end`.
struct Averaged {
    stretches: Vec<Stretch>,
    /// ∫ x dt from 0 to each stretch's start.
    integral: Vec<f64>,
    end_t: f64,
    end_x: f64,
    window: f64,
    offset: f64,
    pre_u: f64,
    pre_a: f64,
}

impl Averaged {
    fn new(stretches: Vec<Stretch>, end_t: f64, end_x: f64, window: f64) -> Self {
        let mut integral = Vec::with_capacity(stretches.len());
        let mut acc = 0.0;
        for (k, st) in stretches.iter().enumerate() {
            integral.push(acc);
            let t1 = stretches.get(k + 1).map_or(end_t, |n| n.t0);
            let h = t1 - st.t0;
            acc += st.x0 * h + st.v0 * h * h / 2.0 + st.a * h * h * h / 6.0;
        }
        Self {
            stretches,
            integral,
            end_t,
            end_x,
            window,
            offset: 0.0,
            pre_u: 0.0,
            pre_a: 0.0,
        }
    }

    /// Duration of the averaged motion: the raw one's plus the window.
    fn duration(&self) -> f64 {
        self.end_t + self.window
    }

    fn locate(&self, t: f64) -> usize {
        self.stretches.partition_point(|s| s.t0 <= t).max(1) - 1
    }

    /// Raw position, speed and acceleration at `t`.
    fn raw(&self, t: f64) -> (f64, f64, f64) {
        if t < 0.0 {
            let (u, a) = (self.pre_u, self.pre_a);
            return (u * t + a * t * t / 2.0, u + a * t, a);
        }
        if t >= self.end_t || self.stretches.is_empty() {
            return (self.end_x, 0.0, 0.0);
        }
        let st = self.stretches[self.locate(t)];
        let h = t - st.t0;
        (
            st.x0 + st.v0 * h + st.a * h * h / 2.0,
            st.v0 + st.a * h,
            st.a,
        )
    }

    /// ∫ x dt from 0 to `t`.
    fn integral(&self, t: f64) -> f64 {
        if t < 0.0 {
            let (u, a) = (self.pre_u, self.pre_a);
            return u * t * t / 2.0 + a * t * t * t / 6.0;
        }
        if self.stretches.is_empty() {
            return self.end_x * t;
        }
        if t >= self.end_t {
            let last = self.stretches.len() - 1;
            let st = self.stretches[last];
            let h = self.end_t - st.t0;
            let at_end =
                self.integral[last] + st.x0 * h + st.v0 * h * h / 2.0 + st.a * h * h * h / 6.0;
            return at_end + self.end_x * (t - self.end_t);
        }
        let k = self.locate(t);
        let st = self.stretches[k];
        let h = t - st.t0;
        self.integral[k] + st.x0 * h + st.v0 * h * h / 2.0 + st.a * h * h * h / 6.0
    }

    /// Averaged position, speed and acceleration at `t`.
    fn at(&self, t: f64) -> (f64, f64, f64) {
        let w = self.window;
        if w <= 0.0 {
            let (x, v, a) = self.raw(t);
            return (x + self.offset, v, a);
        }
        let (x1, v1, _) = self.raw(t);
        let (x0, v0, _) = self.raw(t - w);
        let x = (self.integral(t) - self.integral(t - w)) / w + self.offset;
        (x, (x1 - x0) / w, (v1 - v0) / w)
    }
}

struct DriveProfile<'a> {
    curve: &'a Curve,
    /// Speeds of the raw profile at its nodes (m/s), every `ds` of its arc length.
    v: Vec<f64>,
    motion: Averaged,
}

impl DriveProfile<'_> {
    fn duration(&self) -> f64 {
        self.motion.duration()
    }

    fn state(&self, tau: f64) -> State {
        let (s, v, a) = if tau >= self.duration() {
            (self.curve.length(), 0.0, 0.0)
        } else {
            let (s, v, a) = self.motion.at(tau);
            (s.min(self.curve.length()), v.max(0.0), a)
        };
        let c = self.curve.eval(s);
        State {
            p: c.p,
            phi: c.heading,
            v,
            a,
            omega: c.kappa * v,
            omega_dot: c.dkappa * v * v + c.kappa * a,
        }
    }
}

/// The profile of a drive entered at speed `v_start` with tangential acceleration
/// `a_start` (both 0 from rest). If the drive is too short or too curved to be entered
/// that way, the raw profile's first speed is below the one it needs.
///
/// The raw profile runs on a stretch `c` shorter than the curve (the distance the
/// averaging adds when it starts from a moving robot) and each of its nodes gets the
/// smallest speed bound within `v_max T` of where the averaged motion can be while the
/// node's speed is in its window, so the averaged speed keeps every bound.
fn drive_profile_from<'a>(
    curve: &'a Curve,
    lim: &Limits,
    v_start: f64,
    a_start: f64,
) -> (DriveProfile<'a>, f64) {
    let len = curve.length();
    let w = lim.window();
    let u = v_start + a_start * w / 2.0;
    let offset = (u * w / 2.0 - a_start * w * w / 6.0).max(0.0);
    let raw_len = (len - offset).max(1e-9);
    // Bounds of the curve itself, every PROFILE_DS.
    let m = ((len / PROFILE_DS).ceil() as usize).max(2);
    let dsm = len / m as f64;
    let bounds: Vec<f64> = (0..=m)
        .map(|i| {
            let s = i as f64 * dsm;
            let sharp = curve.max_abs_sharpness(s - dsm, s + dsm);
            let rate = curve.max_abs_sharpness_rate(s - dsm, s + dsm);
            let mut bound = lim.speed_bound(curve.max_abs_kappa(s - dsm, s + dsm));
            if sharp > 0.0 {
                bound = bound.min((lim.alpha_max() / sharp).sqrt());
            }
            if rate > 0.0 {
                bound = bound.min((lim.yaw_jerk_max() / rate).cbrt());
            }
            bound
        })
        .collect();
    let reach = lim.v_max * w;
    let eroded = |s: f64| {
        let lo = ((s - reach) / dsm).floor().clamp(0.0, m as f64) as usize;
        let hi = ((s + reach) / dsm).ceil().clamp(0.0, m as f64) as usize;
        bounds[lo..=hi]
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min)
    };
    let n = ((raw_len / PROFILE_DS).ceil() as usize).max(2);
    let ds = raw_len / n as f64;
    let a = lim.a_max * (1.0 - 1e-9);
    let mut v: Vec<f64> = (0..=n).map(|i| eroded(i as f64 * ds + offset)).collect();
    v[0] = v[0].min(u);
    v[n] = 0.0;
    for i in 0..n {
        v[i + 1] = v[i + 1].min((v[i] * v[i] + 2.0 * a * ds).sqrt());
    }
    for i in (0..n).rev() {
        v[i] = v[i].min((v[i + 1] * v[i + 1] + 2.0 * a * ds).sqrt());
    }
    let mut stretches = Vec::with_capacity(n);
    let mut t = 0.0;
    for i in 0..n {
        stretches.push(Stretch {
            t0: t,
            x0: i as f64 * ds,
            v0: v[i],
            a: (v[i + 1] * v[i + 1] - v[i] * v[i]) / (2.0 * ds),
        });
        t += 2.0 * ds / (v[i] + v[i + 1]);
    }
    let mut motion = Averaged::new(stretches, t, raw_len, w);
    motion.offset = offset;
    motion.pre_u = u;
    motion.pre_a = a_start;
    (DriveProfile { curve, v, motion }, u)
}

struct TurnProfile {
    at: [f64; 2],
    from: f64,
    sign: f64,
    motion: Averaged,
}

impl TurnProfile {
    fn new(at: [f64; 2], from: f64, delta: f64, lim: &Limits) -> Self {
        let angle = delta.abs();
        let alpha = lim.alpha_max() * (1.0 - 1e-9);
        let w = lim.omega_max().min((angle * alpha).sqrt());
        let t_acc = w / alpha;
        let t_cruise = ((angle - w * w / alpha) / w).max(0.0);
        let th1 = 0.5 * w * t_acc;
        let stretches = vec![
            Stretch {
                t0: 0.0,
                x0: 0.0,
                v0: 0.0,
                a: alpha,
            },
            Stretch {
                t0: t_acc,
                x0: th1,
                v0: w,
                a: 0.0,
            },
            Stretch {
                t0: t_acc + t_cruise,
                x0: th1 + w * t_cruise,
                v0: w,
                a: -alpha,
            },
        ];
        let motion = Averaged::new(stretches, 2.0 * t_acc + t_cruise, angle, lim.window());
        Self {
            at,
            from,
            sign: delta.signum(),
            motion,
        }
    }

    fn duration(&self) -> f64 {
        self.motion.duration()
    }

    fn state(&self, tau: f64) -> State {
        let (th, om, od) = if tau <= 0.0 {
            (0.0, 0.0, 0.0)
        } else if tau >= self.duration() {
            (self.motion.end_x, 0.0, 0.0)
        } else {
            self.motion.at(tau)
        };
        State {
            p: self.at,
            phi: self.from + self.sign * th,
            v: 0.0,
            a: 0.0,
            omega: self.sign * om,
            omega_dot: self.sign * od,
        }
    }
}

enum Profile<'a> {
    /// A drive; `true` backwards.
    Drive(DriveProfile<'a>, bool),
    Turn(TurnProfile),
}

impl Profile<'_> {
    fn duration(&self) -> f64 {
        match self {
            Profile::Drive(d, _) => d.duration(),
            Profile::Turn(t) => t.duration(),
        }
    }
}

fn pc_sample(t: f64, s: &State, d: f64) -> RefSample {
    let (sn, cs) = s.phi.sin_cos();
    let (v, a, w, wd) = (s.v, s.a, s.omega, s.omega_dot);
    RefSample {
        t,
        pose: [s.p[0] + d * cs, s.p[1] + d * sn, s.phi],
        vel: [v * cs - d * w * sn, v * sn + d * w * cs, w],
        acc: [
            a * cs - v * w * sn - d * wd * sn - d * w * w * cs,
            a * sn + v * w * cs + d * wd * cs - d * w * w * sn,
            wd,
        ],
    }
}

/// The state of P0 driving its curve backwards: the body faces against the tangent,
/// the speed and tangential acceleration change sign, ω and ω̇ do not.
fn backwards(s: State) -> State {
    State {
        phi: s.phi + std::f64::consts::PI,
        v: -s.v,
        a: -s.a,
        ..s
    }
}

/// Why a path could not be sampled.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum SampleError {
    /// The first drive is too short or too curved to take the robot at its speed: the
    /// highest entry speed it allows (m/s).
    #[error("the first drive cannot be entered faster than {0:.3} m/s")]
    EntrySpeed(f64),
    /// The motion would take `duration` s (infinite or NaN for limits that cannot move
    /// the robot), more than the `max` s of a trajectory: [`TRAJECTORY_MAX_SAMPLES`]
    /// samples at dt.
    #[error(
        "the motion would take {} s, longer than a trajectory holds \
         ({TRAJECTORY_MAX_SAMPLES} samples, {max:.1} s at this dt); check the \
         speed limits and the wheel radius",
        short_duration(*duration)
    )]
    TooLong {
        /// Duration of the motion (s).
        duration: f64,
        /// The longest motion that fits (s).
        max: f64,
    },
}

/// A crawling limit gives some 1e300 s: printed in full that is 300 digits.
fn short_duration(d: f64) -> String {
    if d.abs() < 1e7 {
        format!("{d:.1}")
    } else {
        format!("{d:.3e}")
    }
}

/// Samples the path `pieces`, starting at `start` (P0 position) with heading
/// `phi_start`, every `dt` seconds from 0 until the robot is at rest at the end
/// (the last sample at `ceil(T / dt) dt`, T the motion's duration). Returns the Pc
/// reference (`d` = P0 → Pc offset) and T; errs if the motion needs more samples than
/// a trajectory holds (see [`sample_pieces_from`]).
pub fn sample_pieces(
    pieces: &[Piece],
    start: [f64; 2],
    phi_start: f64,
    lim: &Limits,
    d: f64,
    dt: f64,
) -> Result<(Vec<RefSample>, f64), SampleError> {
    sample_pieces_from(pieces, start, phi_start, [0.0, 0.0], lim, d, dt)
}

/// [`sample_pieces`] for a robot already moving: `entry` is its forward speed (m/s)
/// and tangential acceleration (m/s²) along the first piece, which must then be a
/// drive starting in the robot's heading with zero curvature. Errs with the highest
/// entry speed the first drive allows if it cannot take the robot that way (too
/// short or too curved, or braking so hard that the averaged profile could not
/// continue it), and, before a sample is taken, if the motion needs more than
/// [`TRAJECTORY_MAX_SAMPLES`] samples (tiny limits make it last for ages; its sample
/// count would overflow). `dt` must be positive and finite.
pub fn sample_pieces_from(
    pieces: &[Piece],
    start: [f64; 2],
    phi_start: f64,
    entry: [f64; 2],
    lim: &Limits,
    d: f64,
    dt: f64,
) -> Result<(Vec<RefSample>, f64), SampleError> {
    let [v_start, a_start] = entry;
    let mut profiles: Vec<Profile> = Vec::with_capacity(pieces.len());
    for (i, p) in pieces.iter().enumerate() {
        let (v0, a0) = if i == 0 {
            (v_start, a_start)
        } else {
            (0.0, 0.0)
        };
        profiles.push(match p {
            Piece::Drive(c) => {
                let (prof, u) = drive_profile_from(c, lim, v0, a0);
                let history_back = v0 - a0 * lim.window() / 2.0;
                if prof.v[0] < u * (1.0 - 1e-9) || u < 0.0 || history_back < -1e-9 {
                    return Err(SampleError::EntrySpeed(prof.v[0]));
                }
                Profile::Drive(prof, false)
            }
            Piece::Reverse(_) if v0 != 0.0 || a0 != 0.0 => {
                return Err(SampleError::EntrySpeed(0.0));
            }
            Piece::Reverse(c) => Profile::Drive(drive_profile_from(c, lim, 0.0, 0.0).0, true),
            Piece::Turn { .. } if v0 > 0.0 || a0 != 0.0 => {
                return Err(SampleError::EntrySpeed(0.0));
            }
            Piece::Turn { at, from, delta } => {
                Profile::Turn(TurnProfile::new(*at, *from, *delta, lim))
            }
        });
    }
    let mut starts = Vec::with_capacity(profiles.len());
    let mut total = 0.0;
    for p in &profiles {
        starts.push(total);
        total += p.duration();
    }
    // Checked as a float: the cast to usize saturates (or is NaN → 0) and the samples
    // would fill the memory, or the loop below never end.
    let steps = (total / dt - 1e-9).ceil().max(0.0);
    if steps.is_nan() || steps >= TRAJECTORY_MAX_SAMPLES as f64 {
        return Err(SampleError::TooLong {
            duration: total,
            max: (TRAJECTORY_MAX_SAMPLES - 1) as f64 * dt,
        });
    }
    let n = steps as usize;
    let mut out = Vec::with_capacity(n + 1);
    let mut piece = 0usize;
    let rest = State {
        p: start,
        phi: phi_start,
        ..State::default()
    };
    for k in 0..=n {
        let t = k as f64 * dt;
        while piece + 1 < profiles.len() && t >= starts[piece + 1] {
            piece += 1;
        }
        let state = match profiles.get(piece) {
            None => rest,
            Some(Profile::Drive(d, false)) => d.state(t - starts[piece]),
            Some(Profile::Drive(d, true)) => backwards(d.state(t - starts[piece])),
            Some(Profile::Turn(tp)) => tp.state(t - starts[piece]),
        };
        out.push(pc_sample(t, &state, d));
    }
    Ok((out, total))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::smooth::Segment;

    fn limits() -> Limits {
        Limits::new(&PlannerLimits::default(), &WmrParams::default())
    }

    #[test]
    fn derived_turn_limits_follow_the_wheels() {
        let l = limits();
        assert!((l.omega_max() - 1.0).abs() < 1e-12);
        assert!((l.alpha_max() - 0.4).abs() < 1e-12);
        assert_eq!(l.speed_bound(0.0), 0.5);
        // κ = 1: lateral bound sqrt(0.3) and wheel bound 0.75 / 1.75.
        assert!((l.speed_bound(1.0) - 0.75 / 1.75).abs() < 1e-12);
    }

    #[test]
    fn long_straight_reaches_v_max_and_takes_the_trapezoid_time() {
        let c = Curve::new(vec![Segment::line([0.0, 0.0], 0.0, 10.0)]);
        let (s, total) =
            sample_pieces(&[Piece::Drive(c)], [0.0, 0.0], 0.0, &limits(), 0.1, 0.001).unwrap();
        // 10 m at 0.5 m/s with 0.3 m/s² ramps: 10/0.5 + 0.5/0.3 s, plus the jerk
        // limit's averaging window 2 a_max / j_max.
        let expect = 20.0 + 0.5 / 0.3 + limits().window();
        assert!((total - expect).abs() < 1e-3, "{total}");
        let vmax = s.iter().map(|r| r.vel[0]).fold(0.0, f64::max);
        assert!((vmax - 0.5).abs() < 1e-9);
        let last = s[s.len() - 1];
        assert!((last.pose[0] - 10.1).abs() < 1e-9 && last.vel[0] == 0.0);
    }

    #[test]
    fn a_motion_longer_than_a_trajectory_is_refused_before_it_is_sampled() {
        let line = || Curve::new(vec![Segment::line([0.0, 0.0], 0.0, 10.0)]);
        let turn = Piece::Turn {
            at: [0.0, 0.0],
            from: 0.0,
            delta: 1.0,
        };
        let crawl = Limits {
            v_max: 1e-300,
            ..limits()
        };
        let tiny_wheel = Limits {
            wheel_radius: 1e-300,
            ..limits()
        };
        // Speeds that underflow to 0 make the duration infinite.
        let no_wheel = Limits {
            wheel_radius: 1e-320,
            ..limits()
        };
        for (lim, piece) in [
            (crawl, Piece::Drive(line())),
            (tiny_wheel, Piece::Drive(line())),
            (tiny_wheel, turn.clone()),
            (no_wheel, Piece::Drive(line())),
            (no_wheel, turn),
        ] {
            let r = sample_pieces(&[piece], [0.0, 0.0], 0.0, &lim, 0.1, 0.001);
            assert!(matches!(r, Err(SampleError::TooLong { .. })), "{r:?}");
        }
        // The limit is a sample count: 22.3 s fits at 1 kHz, not at 100 kHz.
        let r = sample_pieces(&[Piece::Drive(line())], [0.0; 2], 0.0, &limits(), 0.1, 1e-5);
        let Err(SampleError::TooLong { duration, max }) = r else {
            panic!("{r:?}")
        };
        let expect = 20.0 + 0.5 / 0.3 + limits().window();
        assert!((duration - expect).abs() < 1e-3 && (max - 12.0).abs() < 1e-4);
        assert!(
            r.unwrap_err()
                .to_string()
                .contains("longer than a trajectory holds")
        );
    }

    #[test]
    fn sampled_derivatives_match_finite_differences() {
        let first = Segment::clothoid([1.0, 0.0], 0.0, 0.0, 0.5, 1.0);
        let end = first.point(1.0);
        let segs = vec![
            Segment::line([0.0, 0.0], 0.0, 1.0),
            first,
            Segment::clothoid(end, 0.25, 0.5, -0.5, 1.0),
        ];
        let pieces = vec![
            Piece::Turn {
                at: [0.0, 0.0],
                from: 1.0,
                delta: -1.0,
            },
            Piece::Drive(Curve::new(segs)),
        ];
        let dt = 0.001;
        let (s, _) = sample_pieces(&pieces, [0.0, 0.0], 1.0, &limits(), 0.1, dt).unwrap();
        for k in (1..s.len() - 1).step_by(97) {
            for i in 0..3 {
                // Accelerations are piecewise continuous; skip samples next to a jump.
                let smooth = (s[k + 1].acc[i] - s[k - 1].acc[i]).abs() < 1e-3;
                let dv = (s[k + 1].vel[i] - s[k - 1].vel[i]) / (2.0 * dt);
                assert!(
                    !smooth || (dv - s[k].acc[i]).abs() < 2e-3,
                    "k {k} axis {i}: {dv} vs {}",
                    s[k].acc[i]
                );
                let dp = (s[k + 1].pose[i] - s[k - 1].pose[i]) / (2.0 * dt);
                assert!(
                    (dp - s[k].vel[i]).abs() < 2e-3,
                    "k {k} axis {i}: {dp} vs {}",
                    s[k].vel[i]
                );
            }
        }
    }
}
