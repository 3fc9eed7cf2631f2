//! Reference trajectories for Pc: the analytic `figure8` and `circle`, and tabulated
//! trajectories in the CSV format of `model.md` ("Trajectory files").

use crate::model::wrap_angle;
use std::f64::consts::PI;
use std::fmt;

/// The CSV header of a trajectory file (SI units, reference for Pc).
pub const CSV_HEADER: &str = "t,x,y,phi,x_dot,y_dot,phi_dot,x_ddot,y_ddot,phi_ddot";

/// One reference sample for Pc: pose, velocity and acceleration in the world frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RefSample {
    /// Time (s).
    pub t: f64,
    /// `[x, y, φ]` (m, m, rad).
    pub pose: [f64; 3],
    /// `[ẋ, ẏ, φ̇]` (m/s, m/s, rad/s).
    pub vel: [f64; 3],
    /// `[ẍ, ÿ, φ̈]` (m/s², m/s², rad/s²).
    pub acc: [f64; 3],
}

impl RefSample {
    /// The ten CSV columns in header order.
    pub fn to_row(&self) -> [f64; 10] {
        let (p, v, a) = (self.pose, self.vel, self.acc);
        [self.t, p[0], p[1], p[2], v[0], v[1], v[2], a[0], a[1], a[2]]
    }

    /// A sample from the ten CSV columns in header order.
    pub fn from_row(r: [f64; 10]) -> Self {
        Self {
            t: r[0],
            pose: [r[1], r[2], r[3]],
            vel: [r[4], r[5], r[6]],
            acc: [r[7], r[8], r[9]],
        }
    }
}

/// Heading of a planar curve's tangent and its first two time derivatives, given the
/// curve's first three derivatives `(ẋ, ẏ)`, `(ẍ, ÿ)`, `(x⃛, y⃛)`.
fn tangent_heading(d1: [f64; 2], d2: [f64; 2], d3: [f64; 2]) -> [f64; 3] {
    let phi = d1[1].atan2(d1[0]);
    let n = d1[0] * d2[1] - d1[1] * d2[0];
    let dn = d1[0] * d3[1] - d1[1] * d3[0];
    let den = d1[0] * d1[0] + d1[1] * d1[1];
    let dden = 2.0 * (d1[0] * d2[0] + d1[1] * d2[1]);
    [phi, n / den, (dn * den - n * dden) / (den * den)]
}

/// The analytic `figure8`: `x = A sin(wt)`, `y = B sin(2wt)`, heading along the tangent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Figure8 {
    /// Amplitude along x (m).
    pub a: f64,
    /// Amplitude along y (m).
    pub b: f64,
    /// Angular rate (rad/s).
    pub w: f64,
}

impl Default for Figure8 {
    fn default() -> Self {
        Self {
            a: 4.0,
            b: 2.0,
            w: 2.0 * PI / 60.0,
        }
    }
}

impl Figure8 {
    fn sample(&self, t: f64) -> RefSample {
        let (a, b, w) = (self.a, self.b, self.w);
        let (s1, c1) = (w * t).sin_cos();
        let (s2, c2) = (2.0 * w * t).sin_cos();
        let d1 = [a * w * c1, 2.0 * b * w * c2];
        let d2 = [-a * w * w * s1, -4.0 * b * w * w * s2];
        let d3 = [-a * w * w * w * c1, -8.0 * b * w * w * w * c2];
        let h = tangent_heading(d1, d2, d3);
        RefSample {
            t,
            pose: [a * s1, b * s2, h[0]],
            vel: [d1[0], d1[1], h[1]],
            acc: [d2[0], d2[1], h[2]],
        }
    }
}

/// The analytic `circle`: radius R about the origin, counter-clockwise from (R, 0).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Circle {
    /// Radius (m).
    pub radius: f64,
    /// Angular rate (rad/s).
    pub w: f64,
}

impl Default for Circle {
    fn default() -> Self {
        Self {
            radius: 3.0,
            w: 2.0 * PI / 60.0,
        }
    }
}

impl Circle {
    fn sample(&self, t: f64) -> RefSample {
        let (r, w) = (self.radius, self.w);
        let (s, c) = (w * t).sin_cos();
        let d1 = [-r * w * s, r * w * c];
        let d2 = [-r * w * w * c, -r * w * w * s];
        let d3 = [r * w * w * w * s, -r * w * w * w * c];
        let h = tangent_heading(d1, d2, d3);
        RefSample {
            t,
            pose: [r * c, r * s, h[0]],
            vel: [d1[0], d1[1], h[1]],
            acc: [d2[0], d2[1], h[2]],
        }
    }
}

/// A trajectory given as samples (from a CSV file or the planner), interpolated
/// linearly between samples, φ along the shorter arc; past the last sample the last
/// pose is held with zero derivatives.
#[derive(Debug, Clone, PartialEq)]
pub struct Tabulated {
    samples: Vec<RefSample>,
}

impl Tabulated {
    /// Builds a tabulated trajectory from samples that satisfy the file rules
    /// (at least one sample, `t` starting at 0 and strictly increasing, all finite).
    pub fn new(samples: Vec<RefSample>) -> Result<Self, TrajectoryError> {
        check_samples(&samples)?;
        Ok(Self { samples })
    }

    /// The samples.
    pub fn samples(&self) -> &[RefSample] {
        &self.samples
    }

    fn sample(&self, t: f64) -> RefSample {
        let s = &self.samples;
        let last = s[s.len() - 1];
        if t >= last.t {
            return RefSample {
                t,
                pose: last.pose,
                vel: [0.0; 3],
                acc: [0.0; 3],
            };
        }
        // First index whose time is > t; t >= s[0].t = 0 for every cycle time.
        let hi = s.partition_point(|p| p.t <= t).max(1);
        let (p0, p1) = (s[hi - 1], s[hi]);
        let u = (t - p0.t) / (p1.t - p0.t);
        let lerp = |a: f64, b: f64| a + u * (b - a);
        let lerp3 =
            |a: [f64; 3], b: [f64; 3]| [lerp(a[0], b[0]), lerp(a[1], b[1]), lerp(a[2], b[2])];
        let mut pose = lerp3(p0.pose, p1.pose);
        pose[2] = p0.pose[2] + u * wrap_angle(p1.pose[2] - p0.pose[2]);
        RefSample {
            t,
            pose,
            vel: lerp3(p0.vel, p1.vel),
            acc: lerp3(p0.acc, p1.acc),
        }
    }
}

/// Every reference the stack can track.
#[derive(Debug, Clone, PartialEq)]
pub enum Trajectory {
    /// The analytic figure eight (60 s).
    Figure8(Figure8),
    /// The analytic circle (60 s).
    Circle(Circle),
    /// Samples from a file or the planner.
    Tabulated(Tabulated),
}

/// Duration of one lap of the analytic trajectories (s).
pub const ANALYTIC_DURATION: f64 = 60.0;

impl Trajectory {
    /// A plan's points, as the trajectory topic carries them, as a tabulated reference.
    pub fn from_points(
        points: &[crate::messages::TrajectoryPoint],
    ) -> Result<Self, TrajectoryError> {
        let samples = points.iter().map(|p| RefSample::from_row(p.v)).collect();
        Tabulated::new(samples).map(Trajectory::Tabulated)
    }

    /// The reference at time `t` (s). Allocation-free.
    pub fn sample(&self, t: f64) -> RefSample {
        match self {
            Trajectory::Figure8(f) => f.sample(t),
            Trajectory::Circle(c) => c.sample(t),
            Trajectory::Tabulated(tab) => tab.sample(t),
        }
    }

    /// The default run duration: 60 s for the analytic ones, the last sample's `t` otherwise.
    pub fn default_duration(&self) -> f64 {
        match self {
            Trajectory::Figure8(_) | Trajectory::Circle(_) => ANALYTIC_DURATION,
            Trajectory::Tabulated(t) => t.samples[t.samples.len() - 1].t,
        }
    }

    /// The initial pose of Pc and body velocities `(v, ω)` by the start rule of
    /// `model.md`: on the reference at `t = 0`, heading φ_d, `v = |(ẋ_d, ẏ_d)|` (signed
    /// by the direction of travel along the heading) and `ω = φ̇_d`.
    pub fn start_state(&self) -> ([f64; 3], f64, f64) {
        let s = self.sample(0.0);
        let speed = s.vel[0].hypot(s.vel[1]);
        let along = s.vel[0] * s.pose[2].cos() + s.vel[1] * s.pose[2].sin();
        let v = if along < 0.0 { -speed } else { speed };
        (s.pose, v, s.vel[2])
    }
}

/// A trajectory file that breaks the format rules.
#[derive(Debug, Clone, PartialEq)]
pub struct TrajectoryError {
    /// 1-based line of the problem (0 = the file as a whole).
    pub line: usize,
    /// What is wrong.
    pub message: String,
}

impl fmt::Display for TrajectoryError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.line == 0 {
            write!(f, "{}", self.message)
        } else {
            write!(f, "line {}: {}", self.line, self.message)
        }
    }
}

impl std::error::Error for TrajectoryError {}

fn check_samples(samples: &[RefSample]) -> Result<(), TrajectoryError> {
    let err = |line, message: String| Err(TrajectoryError { line, message });
    let Some(first) = samples.first() else {
        return err(0, "no samples".into());
    };
    if first.t != 0.0 {
        return err(2, format!("t must start at 0, found {}", first.t));
    }
    for (i, s) in samples.iter().enumerate() {
        if let Some(v) = s.to_row().iter().find(|v| !v.is_finite()) {
            return err(i + 2, format!("non-finite value {v}"));
        }
        if i > 0 && s.t <= samples[i - 1].t {
            return err(
                i + 2,
                format!(
                    "t must strictly increase ({} after {})",
                    s.t,
                    samples[i - 1].t
                ),
            );
        }
    }
    Ok(())
}

/// Parses a trajectory CSV (header [`CSV_HEADER`], ten numeric columns a row).
/// Blank lines are skipped; a trailing `\r` is accepted.
pub fn parse_csv(text: &str) -> Result<Tabulated, TrajectoryError> {
    let mut lines = text.lines().enumerate();
    let header = lines.next().map(|(_, l)| l.trim()).unwrap_or("");
    if header != CSV_HEADER {
        return Err(TrajectoryError {
            line: 1,
            message: format!("header must be '{CSV_HEADER}'"),
        });
    }
    let mut samples = Vec::new();
    for (i, line) in lines {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let mut row = [0.0; 10];
        let mut n = 0;
        for field in line.split(',') {
            if n == 10 {
                return Err(TrajectoryError {
                    line: i + 1,
                    message: "more than 10 columns".into(),
                });
            }
            let field = field.trim();
            row[n] = field.parse::<f64>().map_err(|_| TrajectoryError {
                line: i + 1,
                message: format!(
                    "column '{}' is not a number: '{}'",
                    column_name(n),
                    crate::params::escape_controls(field)
                ),
            })?;
            if !row[n].is_finite() {
                return Err(TrajectoryError {
                    line: i + 1,
                    message: format!("column '{}' is not finite: '{field}'", column_name(n)),
                });
            }
            n += 1;
        }
        if n != 10 {
            return Err(TrajectoryError {
                line: i + 1,
                message: format!("expected 10 columns, found {n}"),
            });
        }
        if let Some(prev) = samples.last().map(|s: &RefSample| s.t) {
            if row[0] <= prev {
                return Err(TrajectoryError {
                    line: i + 1,
                    message: format!("t must strictly increase ({} after {prev})", row[0]),
                });
            }
        } else if row[0] != 0.0 {
            return Err(TrajectoryError {
                line: i + 1,
                message: format!("t must start at 0, found {}", row[0]),
            });
        }
        samples.push(RefSample::from_row(row));
    }
    if samples.is_empty() {
        return Err(TrajectoryError {
            line: 0,
            message: "no samples after the header".into(),
        });
    }
    Ok(Tabulated { samples })
}

fn column_name(i: usize) -> &'static str {
    CSV_HEADER.split(',').nth(i).unwrap_or("?")
}

/// Writes samples as a trajectory CSV; floats in shortest round-trip form, so a
/// written file reads back bit for bit.
pub fn write_csv(samples: &[RefSample], out: &mut impl std::fmt::Write) -> fmt::Result {
    writeln!(out, "{CSV_HEADER}")?;
    for s in samples {
        let r = s.to_row();
        writeln!(
            out,
            "{},{},{},{},{},{},{},{},{},{}",
            r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8], r[9]
        )?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn numeric_derivative(tr: &Trajectory, t: f64, h: f64) -> ([f64; 3], [f64; 3]) {
        let a = tr.sample(t - h);
        let b = tr.sample(t + h);
        let mut dp = [0.0; 3];
        let mut dv = [0.0; 3];
        for i in 0..3 {
            let diff = if i == 2 {
                wrap_angle(b.pose[i] - a.pose[i])
            } else {
                b.pose[i] - a.pose[i]
            };
            dp[i] = diff / (2.0 * h);
            dv[i] = (b.vel[i] - a.vel[i]) / (2.0 * h);
        }
        (dp, dv)
    }

    #[test]
    fn analytic_derivatives_match_finite_differences() {
        for tr in [
            Trajectory::Figure8(Figure8::default()),
            Trajectory::Circle(Circle::default()),
        ] {
            for k in 0..120 {
                let t = 0.5 * k as f64 + 0.25;
                let s = tr.sample(t);
                let (dp, dv) = numeric_derivative(&tr, t, 1e-5);
                for i in 0..3 {
                    assert!((s.vel[i] - dp[i]).abs() < 1e-6, "{tr:?} t={t} vel[{i}]");
                    assert!((s.acc[i] - dv[i]).abs() < 1e-6, "{tr:?} t={t} acc[{i}]");
                }
            }
        }
    }

    #[test]
    fn circle_starts_at_radius_heading_north() {
        let s = Trajectory::Circle(Circle::default()).sample(0.0);
        assert!((s.pose[0] - 3.0).abs() < 1e-12 && s.pose[1].abs() < 1e-12);
        assert!((s.pose[2] - PI / 2.0).abs() < 1e-12);
        assert!((s.vel[2] - 2.0 * PI / 60.0).abs() < 1e-12);
    }

    #[test]
    fn tabulated_interpolates_heading_along_shorter_arc() {
        let mut a = RefSample::default();
        a.pose[2] = 3.0;
        let mut b = RefSample {
            t: 1.0,
            ..Default::default()
        };
        b.pose[2] = -3.0;
        let tab = Trajectory::Tabulated(Tabulated::new(vec![a, b]).unwrap());
        let mid = tab.sample(0.5).pose[2];
        assert!((wrap_angle(mid) - PI).abs() < 0.01 || (wrap_angle(mid) + PI).abs() < 0.01);
    }

    #[test]
    fn tabulated_holds_last_pose_with_zero_derivatives() {
        let a = RefSample::default();
        let b = RefSample::from_row([2.0, 1.0, 2.0, 0.5, 0.3, 0.2, 0.1, 0.1, 0.1, 0.1]);
        let tab = Trajectory::Tabulated(Tabulated::new(vec![a, b]).unwrap());
        let s = tab.sample(5.0);
        assert_eq!(s.pose, [1.0, 2.0, 0.5]);
        assert_eq!(s.vel, [0.0; 3]);
        assert_eq!(s.acc, [0.0; 3]);
        assert_eq!(tab.default_duration(), 2.0);
    }

    #[test]
    fn csv_rejects_bad_files_with_the_line() {
        let h = CSV_HEADER;
        for (text, line, needle) in [
            ("t,x,y\n0,0,0\n".to_string(), 1, "header"),
            (format!("{h}\n"), 0, "no samples"),
            (
                format!("{h}\n0,0,0,0,0,0,0,0,0,0\n0,1,0,0,0,0,0,0,0,0\n"),
                3,
                "increase",
            ),
            (format!("{h}\n1,0,0,0,0,0,0,0,0,0\n"), 2, "start at 0"),
            (format!("{h}\n0,0,0,0,0,0,0,0,0,abc\n"), 2, "not a number"),
            (format!("{h}\n0,0,0,0,0,0,0,0,0,NaN\n"), 2, "not finite"),
            (format!("{h}\n0,0,0,0,0,0,0,0,inf,0\n"), 2, "not finite"),
            (format!("{h}\n0,0,0,0,0,0,0,0,0\n"), 2, "10 columns"),
            (format!("{h}\n0,0,0,0,0,0,0,0,0,0,0\n"), 2, "more than 10"),
            // A lone carriage return is echoed escaped: the message stays one line.
            (
                format!("{h}\n0,1\r2,0,0,0,0,0,0,0,0\n"),
                2,
                "not a number: '1\\r2'",
            ),
        ] {
            let err = parse_csv(&text).unwrap_err();
            assert_eq!(err.line, line, "{text:?}: {err}");
            assert!(err.to_string().contains(needle), "{text:?}: {err}");
        }
    }

    proptest! {
        #[test]
        fn csv_write_then_parse_is_bit_exact(
            rows in proptest::collection::vec(proptest::array::uniform9(-1e6f64..1e6), 1..20)
        ) {
            let samples: Vec<RefSample> = rows
                .iter()
                .enumerate()
                .map(|(i, r)| {
                    let mut row = [0.0; 10];
                    row[0] = i as f64 * 0.37;
                    row[1..].copy_from_slice(r);
                    RefSample::from_row(row)
                })
                .collect();
            let mut text = String::new();
            write_csv(&samples, &mut text).unwrap();
            let back = parse_csv(&text).unwrap();
            prop_assert_eq!(back.samples(), &samples[..]);
        }

        #[test]
        fn csv_parser_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
            let text = String::from_utf8_lossy(&bytes);
            let _ = parse_csv(&text);
            let with_header = format!("{CSV_HEADER}\n{text}");
            let _ = parse_csv(&with_header);
        }
    }
}
