//! The run's series: per controller cycle, what the pictures and the markdown show.

use shared_types::metrics::tracking_error;
use std::ops::Range;
use wmr_record::Recording;

/// Per cycle (per controller status), the quantities the pictures show.
#[derive(Debug, Default)]
pub(super) struct Series {
    /// Time of each cycle (s).
    pub t: Vec<f64>,
    /// The reference pose of Pc `[x, y, φ]` (m, m, rad).
    pub reference: Vec<[f64; 3]>,
    /// The actual pose of Pc (the plant's truth, or the measured pose without one).
    pub actual: Vec<[f64; 3]>,
    /// Tracking error x, y, φ: reference − actual (m, m, rad).
    pub error: [Vec<f64>; 3],
    /// Commanded torque, right and left wheel (N m).
    pub torque: [Vec<f64>; 2],
    /// The AFC estimate with its sign flipped (N m).
    pub afc_flipped: [Vec<f64>; 2],
    /// The true disturbance torque (N m; NaN without truth).
    pub disturbance: [Vec<f64>; 2],
    /// The controller's wake-to-wake period (µs; NaN on the first cycle).
    pub period_us: Vec<f64>,
}

/// Pairs each controller status with the plant's truth at its time (the newest truth
/// not after it); without truth (a real driver), the measured pose stands in.
pub(super) fn series(rec: &Recording) -> Series {
    let mut s = Series::default();
    let truth = &rec.truth;
    let mut i = 0;
    for st in &rec.status {
        while i + 1 < truth.len() && truth[i + 1].t <= st.t + 1e-9 {
            i += 1;
        }
        let tr = truth.get(i).filter(|tr| tr.t <= st.t + 1e-9);
        let actual = tr.map_or(st.measured, |tr| tr.pose_pc);
        let e = tracking_error(st.reference, actual);
        s.t.push(st.t);
        s.reference.push(st.reference);
        s.actual.push(actual);
        for (series, e) in s.error.iter_mut().zip(e) {
            series.push(e);
        }
        for w in 0..2 {
            s.torque[w].push(st.torque[w]);
            s.afc_flipped[w].push(-st.afc_estimate[w]);
            s.disturbance[w].push(tr.map_or(f64::NAN, |tr| tr.disturbance[w]));
        }
        s.period_us.push(if st.period_ns == 0 {
            f64::NAN
        } else {
            st.period_ns as f64 / 1e3
        });
    }
    s
}

/// Every disturbance onset of the run's model, `(t, what)` by time (some may lie
/// outside the run).
pub(super) fn onsets(rec: &Recording) -> Vec<(f64, &'static str)> {
    use plant_proc::DisturbanceTerm;
    let info = &rec.info;
    let mut out = Vec::new();
    for term in info.disturbance_model().terms() {
        match *term {
            DisturbanceTerm::Step { onset, .. } => out.push((onset, "step")),
            DisturbanceTerm::Harmonic { onset, .. } => out.push((onset, "harmonic")),
            DisturbanceTerm::Pulse { start, end, .. } => {
                out.push((start, "pulse start"));
                out.push((end, "pulse end"));
            }
        }
    }
    out.sort_by(|a, b| a.0.total_cmp(&b.0));
    out
}

/// The onsets a picture marks: those inside the run, after its start.
pub(super) fn marked_onsets(rec: &Recording) -> Vec<(f64, &'static str)> {
    let mut out = onsets(rec);
    out.retain(|(t, _)| *t > 0.0 && *t <= rec.info.duration);
    out.dedup_by(|a, b| a.0 == b.0);
    out
}

/// The time axis of the run: 0 to its duration (or the last cycle).
pub(super) fn time_axis(s: &Series, duration: f64) -> Range<f64> {
    let end = s.t.last().copied().unwrap_or(0.0).max(duration);
    0.0..if end > 0.0 { end } else { 1.0 }
}
