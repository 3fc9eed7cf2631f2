//! Loads the simulated robot takes on during a run (`[[payload]]`): at a scenario time,
//! or the first time it comes to rest at a station. The plant's parameters change at
//! that moment ([`WmrParams::with_payload`]); nothing tells the controller.

use shared_types::params::WmrParams;
use shared_types::params::plant::{AT_REST_SPEED, AT_STATION_RADIUS, PayloadSpec};

/// When a load is taken on.
#[derive(Debug, Clone, Copy, PartialEq)]
enum When {
    /// At this scenario time (s).
    At(f64),
    /// The first time P0 rests within [`AT_STATION_RADIUS`] of this point `[x, y]` (m).
    Stop([f64; 2]),
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Load {
    when: When,
    mass: f64,
    inertia: f64,
    offset: f64,
    /// Scenario time it was taken on (s).
    taken: Option<f64>,
}

/// A load taken on: which `[[payload]]` and when.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PayloadEvent {
    /// Index into the params' `payload` list.
    pub index: usize,
    /// Scenario time (s).
    pub t: f64,
}

/// The run's loads, those to come and those taken on.
#[derive(Debug, Clone, Default)]
pub struct Loads {
    loads: Vec<Load>,
}

/// A payload list the plant cannot use.
#[derive(Debug, Clone, PartialEq)]
pub struct PayloadError(pub String);

impl std::fmt::Display for PayloadError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for PayloadError {}

impl Loads {
    /// The loads of `specs` (validated params). A station load needs its position,
    /// which the command that loads the layout fills in.
    pub fn new(specs: &[PayloadSpec]) -> Result<Self, PayloadError> {
        let mut loads = Vec::with_capacity(specs.len());
        for (i, s) in specs.iter().enumerate() {
            let when = match (s.t, s.position, &s.at) {
                (Some(t), _, _) => When::At(t),
                (None, Some(p), _) => When::Stop(p),
                (None, None, Some(name)) => {
                    return Err(PayloadError(format!(
                        "payload[{i}] at '{}': the station's position is unknown (give the \
                         layout, or t = <s>)",
                        shared_types::params::escape_controls(name)
                    )));
                }
                (None, None, None) => {
                    return Err(PayloadError(format!(
                        "payload[{i}]: neither at = \"<station>\" nor t = <s>"
                    )));
                }
            };
            loads.push(Load {
                when,
                mass: s.mass,
                inertia: s.inertia,
                offset: s.offset,
                taken: None,
            });
        }
        Ok(Self { loads })
    }

    /// Whether there are loads at all.
    pub fn is_empty(&self) -> bool {
        self.loads.is_empty()
    }

    /// Takes on every load due at scenario time `t` with P0 at `p0` moving at `(v, ω)`:
    /// the robot's parameters with them on board, or None when none was due.
    pub fn take_on(
        &mut self,
        t: f64,
        p0: [f64; 3],
        v: f64,
        omega: f64,
        robot: &WmrParams,
    ) -> Option<WmrParams> {
        let mut out: Option<WmrParams> = None;
        for load in self.loads.iter_mut().filter(|l| l.taken.is_none()) {
            let due = match load.when {
                When::At(at) => t >= at,
                When::Stop([x, y]) => {
                    (p0[0] - x).hypot(p0[1] - y) <= AT_STATION_RADIUS
                        && v.abs() < AT_REST_SPEED
                        && omega.abs() < AT_REST_SPEED
                }
            };
            if due {
                load.taken = Some(t);
                let base = out.unwrap_or(*robot);
                out = Some(base.with_payload(load.mass, load.inertia, load.offset));
            }
        }
        out
    }

    /// The loads taken on so far, in the params' order.
    pub fn events(&self) -> impl Iterator<Item = PayloadEvent> + '_ {
        self.loads
            .iter()
            .enumerate()
            .filter_map(|(index, l)| l.taken.map(|t| PayloadEvent { index, t }))
    }
}
