//! The least-squares fit of the wheel dynamics in their regressor form (`model.md`,
//! "Identification"): per wheel
//!
//! ```text
//! τ_r = p1 θ̈_r + p2 θ̈_l + p3 φ̇ θ̇_l + p4 tanh(θ̇_r/ω_s) + p5 θ̇_r + p6
//! τ_l = p2 θ̈_r + p1 θ̈_l − p3 φ̇ θ̇_r + p4 tanh(θ̇_l/ω_s) + p5 θ̇_l + p7
//! ```
//!
//! with p = [M̄11/β, M̄12/β, C/β, f_c/β, f_v/β, b_r/β, b_l/β] and τ the commanded torque.
//! The angles and the torques go through the same zero-phase low-pass filter (a
//! second-order Butterworth run forwards and backwards), the rates are central
//! differences of the filtered angles. Intervals come from a delete-one-block
//! jackknife over contiguous stretches of the run, which carries the samples'
//! correlation that a textbook OLS interval would ignore.

use nalgebra::{DMatrix, DVector};

/// Names of the fitted parameters, in order.
pub const NAMES: [&str; 7] = [
    "m11_over_beta",
    "m12_over_beta",
    "coriolis_over_beta",
    "friction_coulomb_over_beta",
    "friction_viscous_over_beta",
    "bias_right_over_beta",
    "bias_left_over_beta",
];

/// Blocks of the jackknife.
pub const BLOCKS: usize = 10;
/// Student's t at 97.5 % for BLOCKS − 1 degrees of freedom.
const T_975: f64 = 2.262;

/// One run's samples, every `dt`: the wheel angles the stack read and the torques it
/// commanded over the following interval.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Samples {
    /// Period (s).
    pub dt: f64,
    /// Wheel angles `[θ_r, θ_l]` at `t_k` (rad).
    pub angle: Vec<[f64; 2]>,
    /// The torque commanded at `t_k`, held over `[t_k, t_{k+1}]` (N m).
    pub torque: Vec<[f64; 2]>,
    /// Whether the command at `t_k` was applied as commanded (tracking, not saturated,
    /// not braked).
    pub valid: Vec<bool>,
}

/// What the fit needs of the robot besides the samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geometry {
    /// Wheel radius (m).
    pub wheel_radius: f64,
    /// Half-track (m).
    pub half_track: f64,
    /// Speed over which the Coulomb friction rises (rad/s).
    pub friction_smoothing_speed: f64,
    /// Time constant of the drive's current loop (s; 0: none): the torque applied follows
    /// the command through this lag, which the fit applies to the commands (left out, it
    /// would read as a viscous term of −τ_i M̄ ω²).
    pub current_loop_time_constant: f64,
}

/// A fitted parameter vector with its intervals.
#[derive(Debug, Clone, PartialEq)]
pub struct Fit {
    /// The estimates, in [`NAMES`] order.
    pub p: [f64; 7],
    /// Their 95 % intervals `[lo, hi]`.
    pub ci95: [[f64; 2]; 7],
    /// RMS of the torque residual (N m).
    pub residual_rms: f64,
    /// Condition number of the column-scaled regressor.
    pub condition_number: f64,
    /// Rows used (two per sample).
    pub rows: usize,
    /// The jackknife's replicates (one per block left out), for quantities derived from
    /// two fits of the same partition.
    pub replicates: Vec<[f64; 7]>,
    /// The fit with the speeds smoothed at half the cut-off: the estimate of the
    /// smoothing's bias that the intervals add.
    pub alt: [f64; 7],
    /// `[t, torque, fitted torque]` of the right wheel (s, N m, N m), every 20th sample.
    pub series: Vec<[f64; 3]>,
}

/// Cut-off of the filter against the encoder's quantisation (Hz), before the columns
/// are made: far above the maneuver's content.
pub const PRE_HZ: f64 = 10.0;

/// Low-pass cut-off of the filter (Hz): above the maneuver's bursts (≤ 1.2 Hz and their
/// windows), far below the encoder's quantisation noise differenced at 1 kHz.
pub const CUTOFF_HZ: f64 = 4.0;

/// The fit of `s`; Err names what is missing (too few valid samples, no excitation).
pub fn fit(s: &Samples, g: &Geometry) -> Result<Fit, String> {
    let (x, y, times) = regression(s, g, PRE_HZ)?;
    let p =
        solve(&x, &y).ok_or("the regressor is singular: the run did not excite the dynamics")?;
    let resid = &x * &p - &y;
    let residual_rms = (resid.norm_squared() / y.len() as f64).sqrt();
    // The right wheel's filtered torque and the fit's, every 20th sample, to draw.
    let predicted = &x * &p;
    let series = (0..times.len())
        .step_by(20)
        .map(|i| [times[i], y[2 * i], predicted[2 * i]])
        .collect();
    let condition_number = condition(&x);
    // Delete-one-block jackknife over contiguous stretches of rows.
    let n = x.nrows();
    let block = n / BLOCKS;
    let mut replicates = Vec::with_capacity(BLOCKS);
    for j in 0..BLOCKS {
        let keep: Vec<usize> = (0..n).filter(|&i| i / block.max(1) != j).collect();
        let xs = x.select_rows(keep.iter());
        let ys = y.select_rows(keep.iter());
        let pj = solve(&xs, &ys).ok_or("a stretch of the run alone carries the excitation of a parameter: make the maneuver longer")?;
        replicates.push(to_array(&pj));
    }
    let p = to_array(&p);
    // The bias of the speeds' smoothing falls with the square of its cut-off: the fit at
    // half of it is off by about four times as much, so their difference bounds it.
    let (xa, ya, _) = regression(s, g, PRE_HZ / 2.0)?;
    let alt = solve(&xa, &ya).map(|v| to_array(&v)).unwrap_or(p);
    let ci95 = intervals(&p, &replicates, &alt);
    Ok(Fit {
        p,
        alt,
        series,
        ci95,
        residual_rms,
        condition_number,
        rows: n,
        replicates,
    })
}

/// The 95 % intervals of `estimate`: the jackknife's from its `replicates`, widened by
/// the smoothing's bias bound, `|estimate − alt|` (`alt` the estimate with the speeds
/// smoothed at half the cut-off).
pub fn intervals<const N: usize>(
    estimate: &[f64; N],
    replicates: &[[f64; N]],
    alt: &[f64; N],
) -> [[f64; 2]; N] {
    let b = replicates.len() as f64;
    std::array::from_fn(|i| {
        let mean = replicates.iter().map(|r| r[i]).sum::<f64>() / b;
        let var = (b - 1.0) / b
            * replicates
                .iter()
                .map(|r| (r[i] - mean).powi(2))
                .sum::<f64>();
        let half = T_975 * var.sqrt() + (estimate[i] - alt[i]).abs();
        [estimate[i] - half, estimate[i] + half]
    })
}

fn to_array(v: &DVector<f64>) -> [f64; 7] {
    std::array::from_fn(|i| v[i])
}

/// Least squares through the SVD (robust to a poorly scaled regressor).
fn solve(x: &DMatrix<f64>, y: &DVector<f64>) -> Option<DVector<f64>> {
    let scale = column_norms(x);
    let xs = scaled(x, &scale);
    let svd = xs.svd(true, true);
    let smax = svd.singular_values.max();
    if smax.is_nan() || smax <= 0.0 || svd.singular_values.min() < 1e-10 * smax {
        return None;
    }
    let q = svd.solve(y, 1e-12 * smax).ok()?;
    Some(DVector::from_iterator(
        q.len(),
        q.iter().zip(&scale).map(|(v, s)| v / s),
    ))
}

fn column_norms(x: &DMatrix<f64>) -> Vec<f64> {
    (0..x.ncols())
        .map(|j| x.column(j).norm().max(f64::MIN_POSITIVE))
        .collect()
}

fn scaled(x: &DMatrix<f64>, scale: &[f64]) -> DMatrix<f64> {
    let mut xs = x.clone();
    for (j, s) in scale.iter().enumerate() {
        xs.column_mut(j).scale_mut(1.0 / s);
    }
    xs
}

fn condition(x: &DMatrix<f64>) -> f64 {
    let sv = scaled(x, &column_norms(x)).singular_values();
    sv.max() / sv.min()
}

/// The regressor, the torques, and each row pair's time (s).
type Regression = (DMatrix<f64>, DVector<f64>, Vec<f64>);

/// The stacked rows (right then left wheel, per valid sample) and the torques.
///
/// The regression is filtered as a whole: every column and the torque go through the
/// same low-pass ([`CUTOFF_HZ`]), so the friction's turn at a reversal is smoothed alike
/// on both sides of the equation; a sample is used only where the filter's reach holds
/// no command that was not applied as commanded.
fn regression(s: &Samples, g: &Geometry, pre_hz: f64) -> Result<Regression, String> {
    let n = s.angle.len();
    if s.torque.len() != n || s.valid.len() != n || n < 100 {
        return Err(format!(
            "{n} samples: too few to fit (the run was too short)"
        ));
    }
    let dt = s.dt;
    // The linear columns (accelerations, speed) from the raw angles: the low-pass
    // commutes with them, so they see exactly the torque's filter. The nonlinear ones
    // (the Coulomb shape, the Coriolis product) from speeds smoothed against the
    // encoder's quantisation first ([`PRE_HZ`], far above the maneuver's content).
    let raw: [Vec<f64>; 2] = std::array::from_fn(|w| s.angle.iter().map(|a| a[w]).collect());
    let pre: [Vec<f64>; 2] = std::array::from_fn(|w| zero_phase_lowpass(&raw[w], pre_hz, dt));
    let (r, b, ws) = (g.wheel_radius, g.half_track, g.friction_smoothing_speed);
    let applied = applied_torque(&s.torque, g.current_loop_time_constant, dt);
    // Raw columns per wheel: θ̈ of this wheel, of the other, the Coriolis product, the
    // Coulomb shape, the speed; and the torque acting over [t_{k−1}, t_{k+1}].
    let mut cols: [[Vec<f64>; 6]; 2] = Default::default();
    for k in 0..n {
        let (km, kp) = (k.saturating_sub(1), (k + 1).min(n - 1));
        let span = (kp - km).max(1) as f64 * dt;
        let rate = |a: &[Vec<f64>; 2], w: usize| (a[w][kp] - a[w][km]) / span;
        let acc = |w: usize| {
            if k == 0 || k + 1 == n {
                0.0
            } else {
                (raw[w][k + 1] - 2.0 * raw[w][k] + raw[w][k - 1]) / (dt * dt)
            }
        };
        let (wr, wl) = (rate(&pre, 0), rate(&pre, 1));
        let yaw = r * (wr - wl) / (2.0 * b);
        let tau = |w: usize| 0.5 * (applied[km][w] + applied[k][w]);
        let right = [
            acc(0),
            acc(1),
            yaw * wl,
            (wr / ws).tanh(),
            rate(&raw, 0),
            tau(0),
        ];
        let left = [
            acc(1),
            acc(0),
            -yaw * wr,
            (wl / ws).tanh(),
            rate(&raw, 1),
            tau(1),
        ];
        for i in 0..6 {
            cols[0][i].push(right[i]);
            cols[1][i].push(left[i]);
        }
    }
    let filtered: [[Vec<f64>; 6]; 2] = std::array::from_fn(|w| {
        std::array::from_fn(|i| zero_phase_lowpass(&cols[w][i], CUTOFF_HZ, dt))
    });
    // A sample is used when no command within the filter's reach was left out.
    let reach = (1.0 / (CUTOFF_HZ * dt)).ceil() as usize;
    let mut near_invalid = vec![false; n];
    for k in (0..n).filter(|&k| !s.valid[k]) {
        let end = (k + reach + 1).min(n);
        near_invalid[k.saturating_sub(reach)..end].fill(true);
    }
    let mut rows = Vec::new();
    let mut out = Vec::new();
    let mut times = Vec::new();
    for k in reach..n.saturating_sub(reach) {
        if near_invalid[k] {
            continue;
        }
        times.push(k as f64 * dt);
        for (w, bias) in [(0, [1.0, 0.0]), (1, [0.0, 1.0])] {
            let c = &filtered[w];
            rows.push([
                c[0][k], c[1][k], c[2][k], c[3][k], c[4][k], bias[0], bias[1],
            ]);
            out.push(c[5][k]);
        }
    }
    if rows.len() < 200 {
        return Err(format!(
            "{} valid samples: too few to fit (the commands were saturated or braked)",
            rows.len() / 2
        ));
    }
    let x = DMatrix::from_fn(rows.len(), 7, |i, j| rows[i][j]);
    Ok((x, DVector::from_vec(out), times))
}

/// The mean torque over each interval when the command reaches the motor through a
/// first-order lag of `tau_i` (the plant's current loop: exact for a command held over
/// the interval); the commands themselves when `tau_i` is 0.
fn applied_torque(cmd: &[[f64; 2]], tau_i: f64, dt: f64) -> Vec<[f64; 2]> {
    if tau_i <= 0.0 {
        return cmd.to_vec();
    }
    let e = (-dt / tau_i).exp();
    let f = tau_i / dt * (1.0 - e);
    let mut now = [0.0; 2];
    cmd.iter()
        .map(|c| {
            let mean = std::array::from_fn(|w| c[w] + (now[w] - c[w]) * f);
            now = std::array::from_fn(|w| c[w] + (now[w] - c[w]) * e);
            mean
        })
        .collect()
}

/// `v` through a second-order Butterworth low-pass at `cutoff_hz`, forwards then
/// backwards (zero phase), each pass started at rest on the first value.
pub fn zero_phase_lowpass(v: &[f64], cutoff_hz: f64, dt: f64) -> Vec<f64> {
    let pass = |x: &mut Vec<f64>| {
        let k = (std::f64::consts::PI * cutoff_hz * dt).tan();
        let q = std::f64::consts::SQRT_2;
        let norm = 1.0 / (1.0 + q * k + k * k);
        let (b0, b1, b2) = (k * k * norm, 2.0 * k * k * norm, k * k * norm);
        let (a1, a2) = (2.0 * (k * k - 1.0) * norm, (1.0 - q * k + k * k) * norm);
        let first = x.first().copied().unwrap_or(0.0);
        let (mut x1, mut x2, mut y1, mut y2) = (first, first, first, first);
        for s in x.iter_mut() {
            let x0 = *s;
            let y0 = b0 * x0 + b1 * x1 + b2 * x2 - a1 * y1 - a2 * y2;
            (x2, x1, y2, y1) = (x1, x0, y1, y0);
            *s = y0;
        }
    };
    let mut x = v.to_vec();
    pass(&mut x);
    x.reverse();
    pass(&mut x);
    x.reverse();
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_filter_passes_a_slow_sine_in_phase_and_removes_a_fast_one() {
        let dt = 0.001;
        let slow: Vec<f64> = (0..20_000)
            .map(|k| (k as f64 * dt * 2.0 * std::f64::consts::PI * 0.5).sin())
            .collect();
        let fast: Vec<f64> = (0..20_000)
            .map(|k| (k as f64 * dt * 2.0 * std::f64::consts::PI * 100.0).sin())
            .collect();
        let ys = zero_phase_lowpass(&slow, CUTOFF_HZ, dt);
        let yf = zero_phase_lowpass(&fast, CUTOFF_HZ, dt);
        for k in 5_000..15_000 {
            assert!(
                (ys[k] - slow[k]).abs() < 1e-3,
                "{k}: {} vs {}",
                ys[k],
                slow[k]
            );
            assert!(yf[k].abs() < 1e-3);
        }
    }

    #[test]
    fn a_run_without_motion_is_refused_as_not_excited() {
        let n = 5000;
        let s = Samples {
            dt: 0.001,
            angle: vec![[0.0; 2]; n],
            torque: vec![[0.0; 2]; n],
            valid: vec![true; n],
        };
        let g = Geometry {
            wheel_radius: 0.15,
            half_track: 0.75,
            friction_smoothing_speed: 0.05,
            current_loop_time_constant: 0.0,
        };
        let e = fit(&s, &g).unwrap_err();
        assert!(e.contains("excite"), "{e}");
    }
}
