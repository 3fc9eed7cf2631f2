//! From a waypoint polyline to a path of P0: drives along curves (curvature-continuous,
//! G2, in the smooth style) and turns in place.
//!
//! Smooth style: each corner of the polyline becomes a symmetric pair of curvature
//! ramps (κ growing from 0 to κ_max and back to 0), joined by straight lines. Each ramp
//! follows the smoothstep `κ(s) = κ_max (3u² − 2u³)`, `u = s/L`, rather than a
//! clothoid's straight line: its slope κ' is 0 at both ends, so κ and κ' are both
//! continuous along a drive, and so is `ω̇ = κ' v² + κ a` (a clothoid pair's κ' steps
//! at its three joints, and the wheel torques with it). The ramp turns by the same
//! κ_max L / 2 as a clothoid of the same length and ends; its peak |κ'| (at u = 1/2)
//! is 1.5 times the clothoid's, which the speed profile's yaw-acceleration bound
//! accounts for point by point. Positions are integrals of (cos θ, sin θ) over the
//! exact heading, evaluated by numeric integration (Simpson's rule). A corner whose
//! ramps would collide (checked every resolution / 4: P0 where the enclosing
//! circle fits, or else the footprint at the curve's heading, exactly, with the margin
//! widened by the most the body moves between two checked points) is shrunk until it
//! fits; a corner that cannot be fitted (too small, or sharper than
//! [`MAX_DEFLECTION`]) becomes a stop with a turn in place.
//! Crisp style: straight segments, stopping and turning in place at every corner.
//! Arcs style (most likely the paper's "crisp" trajectory: it turns at speed, yet its
//! orientation error spikes at every turn): each corner becomes a circular arc tangent
//! to both lines, so the heading is continuous but κ steps from 0 to ±1/R at the arc's
//! ends (G1). Its radius comes from the tangent length as for the clothoid corners, and
//! it is shrunk, or falls back to a turn in place, by the same rules.
//! Every leg starts by turning in place from the rest heading to the first segment's
//! direction and ends by turning in place to the target's heading.

use crate::geom::Point;
use crate::grid::Grid;
use shared_types::params::escape_controls;
use shared_types::wrap_angle;

/// Corners turning more than this (rad) are always taken by stopping and turning in place.
pub const MAX_DEFLECTION: f64 = 2.6;
/// Smallest tangent length (m) of a smoothed corner before it becomes a turn in place.
pub const MIN_CORNER: f64 = 0.05;
/// Spacing of the stored clothoid positions (m).
const TABLE_DS: f64 = 0.01;

/// The path style. Its names ([`Style::name`]) are those of the command lines
/// (`clap::ValueEnum` with the feature `clap`) and of the stack config.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Style {
    /// Curvature-continuous corners (clothoid pairs).
    Smooth,
    /// Straight segments with stop-and-turn-in-place at corners.
    Crisp,
    /// Straight segments joined by circular arcs taken at speed (curvature steps, G1):
    /// the paper's "crisp" trajectory as its orientation errors describe it.
    Arcs,
}

impl Style {
    /// Every style, in the order the CLIs list them.
    pub const ALL: [Style; 3] = [Style::Smooth, Style::Crisp, Style::Arcs];

    /// The style's name on the command line and in reports.
    pub fn name(self) -> &'static str {
        match self {
            Style::Smooth => "smooth",
            Style::Crisp => "crisp",
            Style::Arcs => "arcs",
        }
    }
}

/// A style name that is none of [`Style::ALL`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "unknown style '{}' (expected {})",
    escape_controls(name),
    style_names()
)]
pub struct ParseStyleError {
    /// The name given.
    pub name: String,
}

fn style_names() -> String {
    let names: Vec<&str> = Style::ALL.iter().map(|st| st.name()).collect();
    names.join(", ")
}

impl std::str::FromStr for Style {
    type Err = ParseStyleError;

    fn from_str(s: &str) -> Result<Self, ParseStyleError> {
        Style::ALL
            .into_iter()
            .find(|st| st.name() == s)
            .ok_or_else(|| ParseStyleError {
                name: s.to_string(),
            })
    }
}

/// How the curvature of a [`Segment`] goes from `kappa0` to its end value.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ramp {
    /// Linearly (a clothoid; with zero sharpness, a line or a circular arc).
    Linear,
    /// Along the smoothstep `κ(s) = κ0 + Δκ (3u² − 2u³)`, `u = s/L`: dκ/ds is 0 at both
    /// ends (peak 1.5 Δκ/L at the middle), so ramps joined to each other or to lines
    /// keep dκ/ds continuous.
    Smooth,
}

/// One element of a drive: `κ(s) = kappa0 + sharpness · s` for a [`Ramp::Linear`]
/// segment (a line has both zero, a circular arc zero sharpness), or from `kappa0` to
/// `kappa0 + sharpness · length` along the smoothstep for a [`Ramp::Smooth`] one.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    /// Start point.
    pub start: Point,
    /// Heading at the start (rad, unwrapped).
    pub heading: f64,
    /// Curvature at the start (1/m).
    pub kappa0: f64,
    /// Mean dκ/ds over the segment, `(κ(L) − κ(0)) / L` (1/m²): a linear ramp's
    /// constant sharpness.
    pub sharpness: f64,
    /// Arc length (m).
    pub length: f64,
    /// The shape of the curvature's change.
    pub ramp: Ramp,
    /// Positions every `TABLE_DS` from the start (curved segments only).
    table: Vec<Point>,
}

/// `∫ (cos θ(s), sin θ(s)) ds` from `s0` to `s1` added to `p` (Simpson's rule, `2n`
/// intervals).
fn integrate(p: Point, theta: impl Fn(f64) -> f64, s0: f64, s1: f64, n: usize) -> Point {
    let n = n.max(1) * 2;
    let h = (s1 - s0) / n as f64;
    let mut acc = [0.0; 2];
    for k in 0..=n {
        let s = s0 + k as f64 * h;
        let w = if k == 0 || k == n {
            1.0
        } else if k % 2 == 1 {
            4.0
        } else {
            2.0
        };
        let th = theta(s);
        acc[0] += w * th.cos();
        acc[1] += w * th.sin();
    }
    [p[0] + acc[0] * h / 3.0, p[1] + acc[1] * h / 3.0]
}

impl Segment {
    /// A straight line.
    pub fn line(start: Point, heading: f64, length: f64) -> Self {
        Self {
            start,
            heading,
            kappa0: 0.0,
            sharpness: 0.0,
            length,
            ramp: Ramp::Linear,
            table: Vec::new(),
        }
    }

    /// A clothoid arc (a line when `kappa0 = sharpness = 0`).
    pub fn clothoid(start: Point, heading: f64, kappa0: f64, sharpness: f64, length: f64) -> Self {
        let mut seg = Self::line(start, heading, length);
        if kappa0 == 0.0 && sharpness == 0.0 {
            return seg;
        }
        seg.kappa0 = kappa0;
        seg.sharpness = sharpness;
        seg.tabulate();
        seg
    }

    /// A smoothstep curvature ramp from `kappa0` to `kappa1` over `length`
    /// (see [`Ramp::Smooth`]).
    pub fn smooth_ramp(start: Point, heading: f64, kappa0: f64, kappa1: f64, length: f64) -> Self {
        let mut seg = Self::line(start, heading, length);
        seg.kappa0 = kappa0;
        seg.sharpness = (kappa1 - kappa0) / length;
        seg.ramp = Ramp::Smooth;
        seg.tabulate();
        seg
    }

    fn tabulate(&mut self) {
        let n = (self.length / TABLE_DS).floor() as usize;
        let mut table = Vec::with_capacity(n + 1);
        let mut p = self.start;
        table.push(p);
        for k in 0..n {
            let s0 = k as f64 * TABLE_DS;
            p = integrate(p, |s| self.heading_at(s), s0, s0 + TABLE_DS, 2);
            table.push(p);
        }
        self.table = table;
    }

    /// `u = s / L` of a smooth ramp, clamped to [0, 1].
    fn unit(&self, s: f64) -> f64 {
        if self.length > 0.0 {
            (s / self.length).clamp(0.0, 1.0)
        } else {
            0.0
        }
    }

    /// Curvature at arc length `s` from the segment's start.
    pub fn kappa(&self, s: f64) -> f64 {
        match self.ramp {
            Ramp::Linear => self.kappa0 + self.sharpness * s,
            Ramp::Smooth => {
                let u = self.unit(s);
                self.kappa0 + self.sharpness * self.length * u * u * (3.0 - 2.0 * u)
            }
        }
    }

    /// dκ/ds at `s` (1/m²).
    pub fn dkappa(&self, s: f64) -> f64 {
        match self.ramp {
            Ramp::Linear => self.sharpness,
            Ramp::Smooth => {
                let u = self.unit(s);
                6.0 * self.sharpness * u * (1.0 - u)
            }
        }
    }

    /// d²κ/ds² at `s` (1/m³), within the segment (a linear ramp's is 0; where it meets
    /// a line, its dκ/ds steps instead).
    pub fn ddkappa(&self, s: f64) -> f64 {
        match self.ramp {
            Ramp::Linear => 0.0,
            Ramp::Smooth => 6.0 * self.sharpness * (1.0 - 2.0 * self.unit(s)) / self.length,
        }
    }

    /// Largest |dκ/ds| within the segment (1/m²).
    pub fn peak_sharpness(&self) -> f64 {
        match self.ramp {
            Ramp::Linear => self.sharpness.abs(),
            Ramp::Smooth => 1.5 * self.sharpness.abs(),
        }
    }

    /// Largest |d²κ/ds²| within the segment (1/m³).
    pub fn peak_sharpness_rate(&self) -> f64 {
        match self.ramp {
            Ramp::Linear => 0.0,
            Ramp::Smooth => 6.0 * self.sharpness.abs() / self.length,
        }
    }

    /// Largest |dκ/ds| over `[lo, hi]` (segment coordinates, clamped to the segment):
    /// a smooth ramp's |κ'| rises to the middle and falls after it.
    pub fn max_abs_dkappa(&self, lo: f64, hi: f64) -> f64 {
        match self.ramp {
            Ramp::Linear => self.sharpness.abs(),
            Ramp::Smooth => {
                let lo = lo.clamp(0.0, self.length);
                let hi = hi.clamp(lo, self.length);
                self.dkappa((0.5 * self.length).clamp(lo, hi)).abs()
            }
        }
    }

    /// Heading at `s`.
    pub fn heading_at(&self, s: f64) -> f64 {
        match self.ramp {
            Ramp::Linear => self.heading + self.kappa0 * s + 0.5 * self.sharpness * s * s,
            Ramp::Smooth => {
                // ∫ (3u² − 2u³) L du = L (u³ − u⁴/2); past the ends κ is held.
                let l = self.length;
                let u = self.unit(s);
                let beyond = (s - l).max(0.0);
                self.heading
                    + self.kappa0 * s
                    + self.sharpness * l * l * u * u * u * (1.0 - 0.5 * u)
                    + self.sharpness * l * beyond
            }
        }
    }

    /// Position at `s` (0 ≤ s ≤ length).
    pub fn point(&self, s: f64) -> Point {
        if self.table.is_empty() {
            let (sn, cs) = self.heading.sin_cos();
            return [self.start[0] + s * cs, self.start[1] + s * sn];
        }
        let k = ((s / TABLE_DS).floor().max(0.0) as usize).min(self.table.len() - 1);
        let s0 = k as f64 * TABLE_DS;
        integrate(self.table[k], |q| self.heading_at(q), s0, s, 2)
    }
}

/// A curve: segments joined with equal position and heading, and in the smooth style
/// equal curvature (G2); the arcs style's curvature steps at its arcs' ends (G1).
#[derive(Debug, Clone, PartialEq)]
pub struct Curve {
    segments: Vec<Segment>,
    offsets: Vec<f64>,
}

/// Pose and curvature of a curve at one arc length.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CurvePoint {
    /// Position.
    pub p: Point,
    /// Heading (rad, unwrapped).
    pub heading: f64,
    /// Curvature κ (1/m).
    pub kappa: f64,
    /// dκ/ds (1/m²).
    pub dkappa: f64,
}

impl Curve {
    /// A curve from consecutive segments.
    pub fn new(segments: Vec<Segment>) -> Self {
        let mut offsets = Vec::with_capacity(segments.len());
        let mut s = 0.0;
        for seg in &segments {
            offsets.push(s);
            s += seg.length;
        }
        Self { segments, offsets }
    }

    /// The segments.
    pub fn segments(&self) -> &[Segment] {
        &self.segments
    }

    /// Total arc length (m).
    pub fn length(&self) -> f64 {
        self.segments.iter().map(|s| s.length).sum()
    }

    fn locate(&self, s: f64) -> (usize, f64) {
        let i = self.offsets.partition_point(|&o| o <= s).max(1) - 1;
        let i = i.min(self.segments.len().saturating_sub(1));
        (i, (s - self.offsets[i]).clamp(0.0, self.segments[i].length))
    }

    /// The curve at arc length `s` (clamped to the curve).
    pub fn eval(&self, s: f64) -> CurvePoint {
        let (i, u) = self.locate(s);
        let seg = &self.segments[i];
        CurvePoint {
            p: seg.point(u),
            heading: seg.heading_at(u),
            kappa: seg.kappa(u),
            dkappa: seg.dkappa(u),
        }
    }

    /// Largest |κ| over `[a, b]` (κ is monotonic on each segment, so its ends suffice).
    pub fn max_abs_kappa(&self, a: f64, b: f64) -> f64 {
        let mut m: f64 = 0.0;
        for (seg, &o) in self.segments.iter().zip(&self.offsets) {
            let (lo, hi) = (a.max(o), b.min(o + seg.length));
            if lo <= hi {
                m = m.max(seg.kappa(lo - o).abs()).max(seg.kappa(hi - o).abs());
            }
        }
        m
    }

    /// Largest |dκ/ds| over `[a, b]`, exactly (a smooth ramp's varies along it).
    pub fn max_abs_sharpness(&self, a: f64, b: f64) -> f64 {
        self.segments
            .iter()
            .zip(&self.offsets)
            .filter(|(seg, o)| a.max(**o) <= b.min(**o + seg.length))
            .map(|(seg, &o)| seg.max_abs_dkappa(a - o, b - o))
            .fold(0.0, f64::max)
    }

    /// Largest |dκ/ds| along the curve (1/m²).
    pub fn peak_sharpness(&self) -> f64 {
        self.segments
            .iter()
            .map(Segment::peak_sharpness)
            .fold(0.0, f64::max)
    }

    /// Largest |d²κ/ds²| within the curve's segments (1/m³).
    pub fn peak_sharpness_rate(&self) -> f64 {
        self.segments
            .iter()
            .map(Segment::peak_sharpness_rate)
            .fold(0.0, f64::max)
    }

    /// Largest |d²κ/ds²| over `[a, b]` (1/m³), bounded by each segment's peak.
    pub fn max_abs_sharpness_rate(&self, a: f64, b: f64) -> f64 {
        self.segments
            .iter()
            .zip(&self.offsets)
            .filter(|(seg, o)| a.max(**o) <= b.min(**o + seg.length))
            .map(|(seg, _)| seg.peak_sharpness_rate())
            .fold(0.0, f64::max)
    }

    /// Largest |κ| along the curve (1/m).
    pub fn peak_kappa(&self) -> f64 {
        self.max_abs_kappa(0.0, self.length())
    }

    /// Points every `step` metres (and the end), for plotting and checks.
    pub fn polyline(&self, step: f64) -> Vec<Point> {
        let len = self.length();
        let n = (len / step).ceil().max(1.0) as usize;
        (0..=n)
            .map(|k| self.eval(len * k as f64 / n as f64).p)
            .collect()
    }
}

/// One piece of a P0 path; the robot is at rest between pieces.
#[derive(Debug, Clone, PartialEq)]
pub enum Piece {
    /// Turn in place at `at` from heading `from` by `delta` (rad, signed).
    Turn {
        /// Where.
        at: Point,
        /// Heading before the turn (rad, unwrapped).
        from: f64,
        /// Signed rotation (rad).
        delta: f64,
    },
    /// Drive along a curve from rest to rest.
    Drive(Curve),
    /// Drive along a curve from rest to rest backwards: the body faces against the
    /// curve's direction (heading = tangent + π), P0's speed is negative.
    Reverse(Curve),
}

impl Piece {
    /// The curve of a drive either way.
    pub fn curve(&self) -> Option<&Curve> {
        match self {
            Piece::Drive(c) | Piece::Reverse(c) => Some(c),
            Piece::Turn { .. } => None,
        }
    }

    /// Length of P0's path along the piece (m; 0 for a turn in place).
    pub fn length(&self) -> f64 {
        self.curve().map_or(0.0, Curve::length)
    }
}

/// Tangent length of a unit-length symmetric pair of smooth ramps turning by |θ|:
/// each half has length 1, so the corner's tangent length is `L · corner_factor(θ)`.
fn corner_factor(theta: f64) -> f64 {
    let th = theta.abs();
    // One smooth ramp of length 1 from κ = 0 to κ = θ turns by θ/2: its heading is
    // θ (s³ − s⁴/2) (see `Segment::heading_at`).
    let end = integrate(
        [0.0, 0.0],
        |s| th * s * s * s * (1.0 - 0.5 * s),
        0.0,
        1.0,
        200,
    );
    end[0] + end[1] * (th / 2.0).tan()
}

fn dir(a: Point, b: Point) -> f64 {
    (b[1] - a[1]).atan2(b[0] - a[0])
}

fn dist(a: Point, b: Point) -> f64 {
    (b[0] - a[0]).hypot(b[1] - a[1])
}

fn along(p: Point, heading: f64, t: f64) -> Point {
    [p[0] + t * heading.cos(), p[1] + t * heading.sin()]
}

/// Whether the footprint stays clear along the curve: at points every resolution / 4,
/// P0 in a free cell (the circle fits) or the footprint at the curve's heading clear by
/// the most any point of the body can move to the next checked point.
pub(crate) fn curve_free(grid: &Grid, segs: &[Segment], reach: f64) -> bool {
    let step = grid.resolution() / 4.0;
    segs.iter().all(|seg| {
        let n = (seg.length / step).ceil().max(1.0) as usize;
        let ds = seg.length / n as f64;
        (0..=n).all(|k| {
            let s = seg.length * k as f64 / n as f64;
            let p = seg.point(s);
            let kappa = seg
                .kappa(s)
                .abs()
                .max(seg.kappa((s + ds).min(seg.length)).abs());
            grid.point_free(p, 0.0)
                || grid.footprint_clear(p, seg.heading_at(s), ds * (1.0 + kappa * reach))
        })
    })
}

/// The pair of smooth curvature ramps of a corner at `v` with incoming heading `h_in`,
/// deflection `theta` and tangent length `t`: κ from 0 up to θ/L and back to 0, each
/// ramp of length L turning by θ/2.
pub(crate) fn corner(v: Point, h_in: f64, theta: f64, t: f64) -> [Segment; 2] {
    let l = t / corner_factor(theta);
    let k = theta / l;
    let first = Segment::smooth_ramp(along(v, h_in + std::f64::consts::PI, t), h_in, 0.0, k, l);
    let mid = first.point(l);
    let second = Segment::smooth_ramp(mid, h_in + theta / 2.0, k, 0.0, l);
    [first, second]
}

/// The circular arc of a corner at `v` with incoming heading `h_in`, deflection
/// `theta` and tangent length `t`: radius `t / tan(|θ| / 2)`, tangent to both lines.
fn arc_corner(v: Point, h_in: f64, theta: f64, t: f64) -> Segment {
    let radius = t / (theta.abs() / 2.0).tan();
    Segment::clothoid(
        along(v, h_in + std::f64::consts::PI, t),
        h_in,
        theta.signum() / radius,
        0.0,
        radius * theta.abs(),
    )
}

/// Builds the pieces of one leg: from `points[0]` at heading `phi_start` along the
/// polyline to its last point, ending at heading `phi_end` (all at rest).
/// `phi_start` is the unwrapped heading the robot has; the returned headings continue
/// it. Returns the pieces and the unwrapped heading at the end.
pub fn leg_pieces(
    grid: &Grid,
    points: &[Point],
    phi_start: f64,
    phi_end: f64,
    style: Style,
) -> (Vec<Piece>, f64) {
    leg_pieces_with(grid, points, &[], phi_start, phi_end, style)
}

/// Appends to `pieces` the turn in place at `at` from `heading` to `target` (the
/// shorter way round; none within 1e-9 rad), and moves `heading` on by it (unwrapped).
pub(crate) fn turn_to(pieces: &mut Vec<Piece>, at: Point, heading: &mut f64, target: f64) {
    let delta = wrap_angle(target - *heading);
    if delta.abs() > 1e-9 {
        pieces.push(Piece::Turn {
            at,
            from: *heading,
            delta,
        });
    }
    *heading += delta;
}

/// [`leg_pieces`] with corners fixed by the search: `fixed[k] = Some(t)` makes the
/// corner at `points[k]` the pair of smooth ramps of tangent length `t` in every style
/// (the search checked its swept footprint; it lies where the robot may not turn in
/// place). Missing entries are free corners. The other corners leave a fixed one's
/// tangent length on their shared segment.
pub fn leg_pieces_with(
    grid: &Grid,
    points: &[Point],
    fixed: &[Option<f64>],
    phi_start: f64,
    phi_end: f64,
    style: Style,
) -> (Vec<Piece>, f64) {
    let fixed_at = |k: usize| fixed.get(k).copied().flatten();
    let mut pieces = Vec::new();
    let mut heading = phi_start;
    let n = points.len();
    if n >= 2 {
        // Unwrapped headings of the segments.
        let mut hs = Vec::with_capacity(n - 1);
        let mut h = heading;
        for w in points.windows(2) {
            h += wrap_angle(dir(w[0], w[1]) - h);
            hs.push(h);
        }
        let lens: Vec<f64> = points.windows(2).map(|w| dist(w[0], w[1])).collect();
        // Tangent length of each interior corner (None = stop and turn).
        let mut tangent: Vec<Option<f64>> = vec![None; n];
        // The corner's curve: a clothoid pair (smooth) or one circular arc (arcs).
        let mut corners: Vec<Option<Vec<Segment>>> = vec![None; n];
        for k in 1..n - 1 {
            if let Some(t) = fixed_at(k) {
                let theta = hs[k] - hs[k - 1];
                tangent[k] = Some(t);
                corners[k] = Some(corner(points[k], hs[k - 1], theta, t).to_vec());
            }
        }
        if matches!(style, Style::Smooth | Style::Arcs) {
            for k in 1..n - 1 {
                if fixed_at(k).is_some() {
                    continue;
                }
                let theta = hs[k] - hs[k - 1];
                if theta.abs() < 1e-9 {
                    tangent[k] = Some(0.0);
                    continue;
                }
                if theta.abs() > MAX_DEFLECTION {
                    continue;
                }
                // The share of segment i (from points[i] to points[i + 1]) this corner
                // may take: all of it at the leg's ends, what a fixed corner at its other
                // end leaves, else half.
                let share = |i: usize, other: usize, at_end: bool| match fixed_at(other) {
                    Some(t) => lens[i] - t,
                    None if at_end => lens[i],
                    None => lens[i] / 2.0,
                };
                let mut t = share(k - 1, k - 1, k == 1).min(share(k, k + 1, k == n - 2));
                while t >= MIN_CORNER {
                    let curve = if style == Style::Arcs {
                        vec![arc_corner(points[k], hs[k - 1], theta, t)]
                    } else {
                        corner(points[k], hs[k - 1], theta, t).to_vec()
                    };
                    if curve_free(grid, &curve, grid.body_reach()) {
                        tangent[k] = Some(t);
                        corners[k] = Some(curve);
                        break;
                    }
                    t *= 0.7;
                }
            }
        }
        let mut segs: Vec<Segment> = Vec::new();
        let mut cursor = points[0];
        turn_to(&mut pieces, cursor, &mut heading, hs[0]);
        for k in 1..n {
            let h_in = hs[k - 1];
            let t_here = if k < n - 1 {
                tangent[k].unwrap_or(0.0)
            } else {
                0.0
            };
            let line_end = along(points[k], h_in + std::f64::consts::PI, t_here);
            let len = dist(cursor, line_end);
            if len > 1e-12 {
                segs.push(Segment::line(cursor, h_in, len));
            }
            if k == n - 1 {
                break;
            }
            match (tangent[k], corners[k].take()) {
                (Some(t), Some(curve)) => {
                    segs.extend(curve);
                    cursor = along(points[k], hs[k], t);
                }
                (Some(_), None) => {
                    cursor = points[k];
                }
                (None, _) => {
                    if !segs.is_empty() {
                        pieces.push(Piece::Drive(Curve::new(std::mem::take(&mut segs))));
                    }
                    heading = h_in;
                    cursor = points[k];
                    turn_to(&mut pieces, cursor, &mut heading, hs[k]);
                }
            }
        }
        if !segs.is_empty() {
            pieces.push(Piece::Drive(Curve::new(segs)));
        }
        heading = hs[n - 2];
    }
    let last = points[n - 1];
    turn_to(&mut pieces, last, &mut heading, phi_end);
    (pieces, heading)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layout::Layout;
    use shared_types::WmrParams;

    #[test]
    fn style_names_are_those_of_the_config_and_the_command_line() {
        use serde::Deserialize;
        use serde::de::value::{Error, StrDeserializer};
        for st in Style::ALL {
            assert_eq!(st.name().parse::<Style>().unwrap(), st);
            let de = StrDeserializer::<Error>::new(st.name());
            assert_eq!(Style::deserialize(de).unwrap(), st);
            #[cfg(feature = "clap")]
            assert_eq!(
                clap::ValueEnum::to_possible_value(&st).unwrap().get_name(),
                st.name()
            );
        }
        #[cfg(feature = "clap")]
        assert_eq!(<Style as clap::ValueEnum>::value_variants(), Style::ALL);
    }

    fn open_grid() -> Grid {
        let l = Layout::from_toml(
            "[floor]\nwidth = 20.0\nheight = 20.0\n[start]\nx = 2.0\ny = 2.0\nphi = 0.0\n\
             [goal]\nx = 8.0\ny = 6.0\nphi = 0.0\n",
        )
        .unwrap();
        Grid::new(&l, &WmrParams::default())
    }

    #[test]
    fn numeric_fresnel_integral_matches_a_reference_value() {
        // C(1) = ∫0^1 cos(π s²/2) ds = 0.7798934003768228, S(1) = 0.4382591473903548.
        let th = |s: f64| 0.5 * std::f64::consts::PI * s * s;
        let p = integrate([0.0, 0.0], th, 0.0, 1.0, 200);
        assert!((p[0] - 0.779_893_400_376_822_8).abs() < 1e-10, "{p:?}");
        assert!((p[1] - 0.438_259_147_390_354_8).abs() < 1e-10, "{p:?}");
    }

    #[test]
    fn smooth_ramp_turns_like_a_clothoid_of_its_length_with_continuous_sharpness() {
        let (l, k) = (1.3, 0.9);
        let ramp = Segment::smooth_ramp([1.0, 2.0], 0.3, 0.0, k, l);
        let clothoid = Segment::clothoid([1.0, 2.0], 0.3, 0.0, k / l, l);
        assert!((ramp.heading_at(l) - clothoid.heading_at(l)).abs() < 1e-12);
        assert!((ramp.kappa(l) - k).abs() < 1e-12 && ramp.kappa(0.0) == 0.0);
        // κ' is 0 at both ends and peaks at 1.5 times the clothoid's in the middle.
        assert!(ramp.dkappa(0.0).abs() < 1e-12 && ramp.dkappa(l).abs() < 1e-12);
        assert!((ramp.dkappa(l / 2.0) - 1.5 * k / l).abs() < 1e-12);
        assert!((ramp.peak_sharpness() - 1.5 * k / l).abs() < 1e-12);
        assert!((ramp.max_abs_dkappa(0.0, 0.2) - ramp.dkappa(0.2)).abs() < 1e-15);
        assert!((ramp.max_abs_dkappa(0.2, 1.0) - 1.5 * k / l).abs() < 1e-12);
        assert!((ramp.peak_sharpness_rate() - ramp.ddkappa(0.0)).abs() < 1e-12);
        // Heading, curvature and its slopes are each other's derivatives, and the
        // tabulated positions follow the heading.
        let h = 1e-5;
        let diff = |f: &dyn Fn(f64) -> f64, s: f64| (f(s + h) - f(s - h)) / (2.0 * h);
        for i in 1..20 {
            let s = l * i as f64 / 20.0;
            let dh = diff(&|q| ramp.heading_at(q), s);
            assert!((dh - ramp.kappa(s)).abs() < 1e-8, "s = {s}");
            let dk = diff(&|q| ramp.kappa(q), s);
            assert!((dk - ramp.dkappa(s)).abs() < 1e-8, "s = {s}");
            let ddk = diff(&|q| ramp.dkappa(q), s);
            assert!((ddk - ramp.ddkappa(s)).abs() < 1e-6, "s = {s}");
            let (p0, p1) = (ramp.point(s - h), ramp.point(s + h));
            let th = ramp.heading_at(s);
            assert!(
                ((p1[0] - p0[0]) / (2.0 * h) - th.cos()).abs() < 1e-6,
                "s = {s}"
            );
            assert!(
                ((p1[1] - p0[1]) / (2.0 * h) - th.sin()).abs() < 1e-6,
                "s = {s}"
            );
        }
    }

    #[test]
    fn corner_ramps_join_both_lines_with_matching_heading_and_zero_curvature() {
        let v = [5.0, 5.0];
        for theta in [0.3, -1.0, std::f64::consts::FRAC_PI_2, 2.5] {
            let [a, b] = corner(v, 0.2, theta, 1.0);
            let end = b.point(b.length);
            let expect = along(v, 0.2 + theta, 1.0);
            assert!(
                dist(end, expect) < 1e-9,
                "θ = {theta}: {end:?} vs {expect:?}"
            );
            assert!((b.heading_at(b.length) - (0.2 + theta)).abs() < 1e-12);
            assert!(b.kappa(b.length).abs() < 1e-12);
            assert!((a.kappa(a.length) - b.kappa0).abs() < 1e-12);
            assert!(a.dkappa(a.length).abs() < 1e-12 && b.dkappa(0.0).abs() < 1e-12);
            assert!(dist(a.point(a.length), b.start) < 1e-15);
        }
    }

    #[test]
    fn smooth_leg_is_one_drive_with_continuous_curvature() {
        let g = open_grid();
        let pts = [[3.0, 3.0], [10.0, 3.0], [10.0, 10.0], [15.0, 15.0]];
        let (pieces, end) = leg_pieces(&g, &pts, 0.0, 1.0, Style::Smooth);
        assert!((end - 1.0).abs() < 1e-12);
        let drives: Vec<&Curve> = pieces
            .iter()
            .filter_map(|p| match p {
                Piece::Drive(c) | Piece::Reverse(c) => Some(c),
                Piece::Turn { .. } => None,
            })
            .collect();
        assert_eq!(drives.len(), 1, "{pieces:?}");
        let c = drives[0];
        let segs = c.segments();
        for w in segs.windows(2) {
            let (a, b) = (&w[0], &w[1]);
            assert!(dist(a.point(a.length), b.start) < 1e-9);
            assert!((a.heading_at(a.length) - b.heading).abs() < 1e-9);
            assert!((a.kappa(a.length) - b.kappa0).abs() < 1e-9);
            // And κ' (so ω̇ = κ' v² + κ a is continuous at speed).
            assert!((a.dkappa(a.length) - b.dkappa(0.0)).abs() < 1e-9);
        }
        assert!(segs.iter().any(|s| s.ramp == Ramp::Smooth), "{segs:?}");
        let end = c.eval(c.length()).p;
        assert!(dist(end, [15.0, 15.0]) < 1e-9, "{end:?}");
        // Ends with a turn to the goal heading 1.0 from π/4.
        match pieces.last() {
            Some(Piece::Turn { from, delta, .. }) => assert!((from + delta - 1.0).abs() < 1e-12),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn arc_corner_is_tangent_to_both_lines_with_constant_curvature() {
        let v = [5.0, 5.0];
        for theta in [0.3, -1.0, std::f64::consts::FRAC_PI_2, 2.5] {
            let a = arc_corner(v, 0.2, theta, 1.0);
            assert!(dist(a.start, along(v, 0.2 + std::f64::consts::PI, 1.0)) < 1e-12);
            assert_eq!(a.heading, 0.2);
            let end = a.point(a.length);
            let expect = along(v, 0.2 + theta, 1.0);
            assert!(
                dist(end, expect) < 1e-9,
                "θ = {theta}: {end:?} vs {expect:?}"
            );
            assert!((a.heading_at(a.length) - (0.2 + theta)).abs() < 1e-12);
            // A circle of radius t / tan(|θ|/2), turning the corner's way.
            let radius = 1.0 / (theta.abs() / 2.0).tan();
            assert_eq!(a.sharpness, 0.0);
            assert!((a.kappa(0.0) * radius - theta.signum()).abs() < 1e-12);
            assert!((a.kappa(a.length) - a.kappa(0.0)).abs() < 1e-15);
            // Every point is on that circle.
            let n = along(
                a.start,
                0.2 + theta.signum() * std::f64::consts::FRAC_PI_2,
                radius,
            );
            for k in 0..=10 {
                let p = a.point(a.length * k as f64 / 10.0);
                assert!((dist(p, n) - radius).abs() < 1e-9, "θ = {theta}, k = {k}");
            }
        }
    }

    #[test]
    fn arcs_leg_is_one_drive_with_continuous_heading_and_curvature_steps() {
        let g = open_grid();
        let pts = [[3.0, 3.0], [10.0, 3.0], [10.0, 10.0], [15.0, 15.0]];
        let (pieces, end) = leg_pieces(&g, &pts, 0.0, 1.0, Style::Arcs);
        assert!((end - 1.0).abs() < 1e-12);
        let drives: Vec<&Curve> = pieces
            .iter()
            .filter_map(|p| match p {
                Piece::Drive(c) | Piece::Reverse(c) => Some(c),
                Piece::Turn { .. } => None,
            })
            .collect();
        assert_eq!(drives.len(), 1, "{pieces:?}");
        let segs = drives[0].segments();
        // Lines and two arcs (the left turn's radius 3.5 m, the right turn's
        // 3.5 / tan(π/8) m; they meet without a line between), no clothoids.
        assert!(segs.iter().all(|s| s.sharpness == 0.0), "{segs:?}");
        let arcs: Vec<f64> = segs
            .iter()
            .filter(|s| s.kappa0 != 0.0)
            .map(|s| s.kappa0)
            .collect();
        assert_eq!(arcs.len(), 2, "{segs:?}");
        assert!((arcs[0] - 1.0 / 3.5).abs() < 1e-12, "{arcs:?}");
        let right = -(std::f64::consts::FRAC_PI_8).tan() / 3.5;
        assert!((arcs[1] - right).abs() < 1e-12, "{arcs:?}");
        for w in segs.windows(2) {
            let (a, b) = (&w[0], &w[1]);
            // G1: position and heading continuous, κ steps at every joint.
            assert!(dist(a.point(a.length), b.start) < 1e-9);
            assert!((a.heading_at(a.length) - b.heading).abs() < 1e-9);
            assert!((b.kappa0 - a.kappa(a.length)).abs() > 0.1, "{a:?} → {b:?}");
        }
        let c = drives[0];
        assert!(dist(c.eval(c.length()).p, [15.0, 15.0]) < 1e-9);
    }

    #[test]
    fn arcs_corners_too_sharp_stop_and_turn_in_place() {
        let g = open_grid();
        // A deflection of 2.8 rad, above MAX_DEFLECTION.
        let pts = [[3.0, 3.0], [10.0, 3.0], along([10.0, 3.0], 2.8, 5.0)];
        let (pieces, _) = leg_pieces(&g, &pts, 0.0, 0.0, Style::Arcs);
        let kinds: Vec<char> = pieces
            .iter()
            .map(|p| match p {
                Piece::Drive(_) => 'D',
                Piece::Reverse(_) => 'R',
                Piece::Turn { .. } => 'T',
            })
            .collect();
        assert_eq!(kinds, vec!['D', 'T', 'D', 'T']);
    }

    #[test]
    fn a_fixed_corner_is_driven_in_every_style_with_the_given_tangent_length() {
        let g = open_grid();
        let pts = [[3.0, 3.0], [10.0, 3.0], [10.0, 10.0], [15.0, 10.0]];
        let fixed = [None, Some(1.3), None, None];
        for style in Style::ALL {
            let (pieces, _) = leg_pieces_with(&g, &pts, &fixed, 0.0, 0.0, style);
            // Crisp stops at the free corner (10, 10) only; the fixed one is a ramp pair
            // from 1.3 m before the vertex to 1.3 m after it.
            let drives: Vec<&Curve> = pieces
                .iter()
                .filter_map(|p| match p {
                    Piece::Drive(c) | Piece::Reverse(c) => Some(c),
                    Piece::Turn { .. } => None,
                })
                .collect();
            let first = drives[0];
            let ramps: Vec<&Segment> = first
                .segments()
                .iter()
                .filter(|s| s.ramp == Ramp::Smooth)
                .collect();
            assert!(ramps.len() >= 2, "{style:?}: {first:?}");
            assert!(dist(ramps[0].start, [8.7, 3.0]) < 1e-9, "{style:?}");
            let end = ramps[1].point(ramps[1].length);
            assert!(dist(end, [10.0, 4.3]) < 1e-9, "{style:?}: {end:?}");
            let turns_at_fixed = pieces
                .iter()
                .any(|p| matches!(p, Piece::Turn { at, .. } if dist(*at, [10.0, 3.0]) < 1e-9));
            assert!(!turns_at_fixed, "{style:?}");
        }
    }

    #[test]
    fn crisp_leg_stops_and_turns_at_every_corner() {
        let g = open_grid();
        let pts = [[3.0, 3.0], [10.0, 3.0], [10.0, 10.0]];
        let (pieces, _) = leg_pieces(&g, &pts, 0.0, 0.0, Style::Crisp);
        let kinds: Vec<char> = pieces
            .iter()
            .map(|p| match p {
                Piece::Drive(_) => 'D',
                Piece::Reverse(_) => 'R',
                Piece::Turn { .. } => 'T',
            })
            .collect();
        assert_eq!(kinds, vec!['D', 'T', 'D', 'T']);
    }
}
