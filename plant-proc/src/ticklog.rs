//! The plant's log of every tick, for identification runs (`plant-proc --tick-log`):
//! the wheel angles the drive reported at tick j, when it took them (a drive read over a
//! link answers after `t_j`, later on a loaded machine) and whether the reading is fresh
//! (a stale one repeats an older reading), and the mean torque the plant applied over
//! `[t_{j−1}, t_j]`, with whether it was applied as the controller commanded it
//! (tracking, not braked) throughout. The plant is the one place that knows when each
//! command took effect; a recording of the stack keeps what the machine leaves it time
//! for, this keeps every tick. Preallocated: logging never allocates.

/// One tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickRecord {
    /// The tick.
    pub seq: u64,
    /// Wheel angles the drive reported at the tick (rad).
    pub wheel_angle: [f64; 2],
    /// Scenario time each wheel's angle was taken at (s): `t_j` for a simulation.
    pub read_at: [f64; 2],
    /// Whether the reading is new (not a stale repeat of an older one).
    pub fresh: bool,
    /// Mean applied torque over `[t_{j−1}, t_j]` (N m).
    pub torque: [f64; 2],
    /// Whether the torque over that interval was the controller's tracking command.
    pub tracking: bool,
}

/// The log: records up to its capacity, the torque in force since its last change.
#[derive(Debug, Clone)]
pub struct TickLog {
    records: Vec<TickRecord>,
    /// Torque in force, and since when (scenario time, s).
    torque: [f64; 2],
    tracking: bool,
    since: f64,
    /// ∫ torque dt since the last tick, and whether every part of it was tracking.
    integral: [f64; 2],
    all_tracking: bool,
    last_tick: f64,
}

impl TickLog {
    /// A log of at most `capacity` ticks.
    pub fn new(capacity: usize) -> Self {
        Self {
            records: Vec::with_capacity(capacity),
            torque: [0.0; 2],
            tracking: false,
            since: 0.0,
            integral: [0.0; 2],
            all_tracking: true,
            last_tick: 0.0,
        }
    }

    fn accumulate(&mut self, t: f64) {
        let span = (t - self.since).max(0.0);
        for w in 0..2 {
            self.integral[w] += self.torque[w] * span;
        }
        if span > 0.0 && !self.tracking {
            self.all_tracking = false;
        }
        self.since = self.since.max(t);
    }

    /// The torque applied from scenario time `t` on, and whether it tracks.
    pub fn torque(&mut self, t: f64, torque: [f64; 2], tracking: bool) {
        self.accumulate(t);
        self.torque = torque;
        self.tracking = tracking;
    }

    /// Tick `seq` at scenario time `t`, the drive reporting `wheel_angle` taken at
    /// `read_at` (fresh, or a stale repeat).
    pub fn tick(
        &mut self,
        seq: u64,
        t: f64,
        wheel_angle: [f64; 2],
        read_at: [f64; 2],
        fresh: bool,
    ) {
        self.accumulate(t);
        let span = t - self.last_tick;
        let torque = if span > 0.0 {
            self.integral.map(|i| i / span)
        } else {
            self.torque
        };
        if self.records.len() < self.records.capacity() {
            self.records.push(TickRecord {
                seq,
                wheel_angle,
                read_at,
                fresh,
                torque,
                tracking: self.all_tracking && span > 0.0,
            });
        }
        self.integral = [0.0; 2];
        self.all_tracking = true;
        self.last_tick = t;
    }

    /// The ticks logged.
    pub fn records(&self) -> &[TickRecord] {
        &self.records
    }

    /// The log as CSV: [`CSV_HEADER`].
    pub fn to_csv(&self) -> String {
        let mut out = String::from(CSV_HEADER);
        out.push('\n');
        for r in &self.records {
            out.push_str(&format!(
                "{},{},{},{},{},{},{},{},{}\n",
                r.seq,
                r.wheel_angle[0],
                r.wheel_angle[1],
                r.read_at[0],
                r.read_at[1],
                u8::from(r.fresh),
                r.torque[0],
                r.torque[1],
                u8::from(r.tracking)
            ));
        }
        out
    }
}

/// The header of [`TickLog::to_csv`].
pub const CSV_HEADER: &str =
    "seq,angle_r,angle_l,read_at_r,read_at_l,fresh,torque_r,torque_l,tracking";

/// Reads [`TickLog::to_csv`] back; Err names the line.
pub fn parse_csv(text: &str) -> Result<Vec<TickRecord>, String> {
    let mut lines = text.lines();
    if lines.next() != Some(CSV_HEADER) {
        return Err(format!("line 1: expected the header {CSV_HEADER}"));
    }
    lines
        .enumerate()
        .map(|(i, l)| {
            let f: Vec<&str> = l.split(',').collect();
            let num = |j: usize| -> Result<f64, String> {
                f.get(j)
                    .and_then(|v| v.parse::<f64>().ok())
                    .ok_or_else(|| format!("line {}: field {} is not a number", i + 2, j + 1))
            };
            Ok(TickRecord {
                seq: num(0)? as u64,
                wheel_angle: [num(1)?, num(2)?],
                read_at: [num(3)?, num(4)?],
                fresh: num(5)? != 0.0,
                torque: [num(6)?, num(7)?],
                tracking: num(8)? != 0.0,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_mean_torque_of_a_tick_weighs_each_command_by_the_time_it_acted() {
        let mut log = TickLog::new(4);
        log.tick(0, 0.0, [0.0; 2], [0.0; 2], true);
        log.torque(0.0, [1.0, 2.0], true);
        log.tick(1, 0.001, [0.1, 0.2], [0.001; 2], true);
        // A command arriving 0.3 ms into the next interval.
        log.torque(0.0013, [3.0, 4.0], true);
        log.tick(2, 0.002, [0.2, 0.4], [0.0023, 0.0024], true);
        let r = log.records();
        assert_eq!(r[1].torque, [1.0, 2.0]);
        assert!((r[2].torque[0] - (0.3 * 1.0 + 0.7 * 3.0)).abs() < 1e-12);
        assert!(r[2].tracking);
        // A braked stretch marks its tick.
        log.torque(0.0025, [0.0; 2], false);
        log.tick(3, 0.003, [0.2, 0.4], [0.0023, 0.0024], false);
        assert!(!log.records()[3].tracking);
        assert!(log.records()[2].fresh && !log.records()[3].fresh);
        // Full: no more records, no allocation.
        log.tick(4, 0.004, [0.2, 0.4], [0.004; 2], true);
        assert_eq!(log.records().len(), 4);
        let back = parse_csv(&log.to_csv()).unwrap();
        assert_eq!(back, log.records());
    }
}
