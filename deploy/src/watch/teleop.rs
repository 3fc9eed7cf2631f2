//! `wmr teleop`'s pure parts: the keys that drive ([`Stick`]), with their deadman, and
//! the view ([`render`]). The command (`command::teleop`) wires them to the stack.
//!
//! A terminal reports key presses, not releases: a key held down repeats (after the
//! terminal's repeat delay, 250–660 ms on common ones). So a key pressed or repeated
//! within [`DEADMAN`] is the operator's hand on the controls; when none comes for that
//! long the hand is off, the command drops to zero and the front end stops sending. The
//! controller's own twist timeout (`[teleop] timeout_ms`) covers a front end that dies.

use super::controller_state_text;
use ratatui::Frame;
use ratatui::layout::{Constraint, Layout};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::Paragraph;
use shared_types::messages::*;

/// How long the hand counts as on the controls after a key (s).
pub const DEADMAN: f64 = 0.75;
/// One key's step of the forward speed (m/s).
pub const STEP_V: f64 = 0.05;
/// One key's step of the yaw rate (rad/s).
pub const STEP_W: f64 = 0.1;

/// What a key does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Key {
    /// ↑ or w: faster forwards (slower backwards).
    Faster,
    /// ↓ or s: slower forwards (faster backwards).
    Slower,
    /// ← or a: turn left (counter-clockwise).
    Left,
    /// → or d: turn right.
    Right,
    /// Space: stop at once (the hand stays on).
    Stop,
    /// q, Esc or Ctrl-C.
    Quit,
}

/// The operator's controls: the commanded twist and when a key last came.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stick {
    v: f64,
    w: f64,
    /// Largest |v| and |ω| the keys step to: the front end's own, narrowed to the
    /// layout's once its scene is known.
    v_max: f64,
    w_max: f64,
    /// The front end's own (`--max-speed`, `--max-turn`).
    cap: [f64; 2],
    last_key: Option<f64>,
}

impl Stick {
    /// Controls at rest, stepping within `v_max` (m/s) and `w_max` (rad/s).
    pub fn new(v_max: f64, w_max: f64) -> Self {
        Self {
            v: 0.0,
            w: 0.0,
            v_max,
            w_max,
            cap: [v_max, w_max],
            last_key: None,
        }
    }

    /// Narrows the limits the keys step within to the layout's `v_max` and `w_max`.
    pub fn narrow(&mut self, v_max: f64, w_max: f64) {
        self.v_max = v_max.min(self.cap[0]);
        self.w_max = w_max.min(self.cap[1]);
        let (v_max, w_max) = (self.v_max, self.w_max);
        self.v = self.v.clamp(-v_max, v_max);
        self.w = self.w.clamp(-w_max, w_max);
    }

    /// A key at time `now` (s).
    pub fn key(&mut self, key: Key, now: f64) {
        // A key after the hand came off starts again from rest.
        if !self.held(now) {
            self.v = 0.0;
            self.w = 0.0;
        }
        // Rounded to µ-units, so repeated steps land on the shown values.
        let step = |x: f64, d: f64, max: f64| (((x + d) * 1e6).round() / 1e6).clamp(-max, max);
        match key {
            Key::Faster => self.v = step(self.v, STEP_V, self.v_max),
            Key::Slower => self.v = step(self.v, -STEP_V, self.v_max),
            Key::Left => self.w = step(self.w, STEP_W, self.w_max),
            Key::Right => self.w = step(self.w, -STEP_W, self.w_max),
            Key::Stop => {
                self.v = 0.0;
                self.w = 0.0;
            }
            Key::Quit => return,
        }
        self.last_key = Some(now);
    }

    /// Whether the hand is on the controls at `now`: a key within [`DEADMAN`].
    pub fn held(&self, now: f64) -> bool {
        self.last_key.is_some_and(|t| now - t <= DEADMAN)
    }

    /// The twist to send at `now`: `Some` while the hand is on the controls.
    pub fn command(&self, now: f64) -> Option<[f64; 2]> {
        self.held(now).then_some([self.v, self.w])
    }
}

/// A gamepad's state as a front end reads it (gilrs's names): the sticks in [-1, 1]
/// (up and right positive) and the buttons held.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Pad {
    /// Left stick, `[x, y]`.
    pub left: [f64; 2],
    /// Right stick, `[x, y]`.
    pub right: [f64; 2],
    /// The left shoulder button (LB / L1) is held: the deadman.
    pub deadman: bool,
    /// The right shoulder button (RB / R1) is held: full speed instead of half.
    pub turbo: bool,
}

/// The gamepad's mapping, as ROS's `teleop_twist_joy` has it: the left stick's y is the
/// forward speed, the right stick's x the turn (right is clockwise), both through a
/// dead zone; nothing moves unless the deadman button is held, and letting go of it
/// stops the twists (a zero twist, then none).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PadMap {
    /// Largest |v| (m/s) and |ω| (rad/s) at full stick with turbo; half without.
    pub max: [f64; 2],
    /// Stick travel ignored round the centre (a worn stick does not creep).
    pub dead_zone: f64,
}

impl Default for PadMap {
    fn default() -> Self {
        Self {
            max: [0.5, 1.0],
            dead_zone: 0.1,
        }
    }
}

impl PadMap {
    /// The twist the pad asks for; `None` while the deadman is not held.
    pub fn twist(&self, pad: &Pad) -> Option<[f64; 2]> {
        if !pad.deadman {
            return None;
        }
        let shape = |x: f64| {
            let x = if x.is_finite() {
                x.clamp(-1.0, 1.0)
            } else {
                0.0
            };
            if x.abs() <= self.dead_zone {
                0.0
            } else {
                x.signum() * (x.abs() - self.dead_zone) / (1.0 - self.dead_zone)
            }
        };
        let scale = if pad.turbo { 1.0 } else { 0.5 };
        Some([
            scale * self.max[0] * shape(pad.left[1]),
            -scale * self.max[1] * shape(pad.right[0]),
        ])
    }
}

/// Everything the view shows.
#[derive(Debug, Clone, Default)]
pub struct View {
    /// The stack.
    pub stack: String,
    /// The twist being sent (none: the hand is off).
    pub sending: Option<[f64; 2]>,
    /// Twists sent so far.
    pub sent: u64,
    /// The controller's newest status.
    pub status: Option<ControllerStatus>,
    /// Measured body twist `[v, ω]` of the robot (from the sensor).
    pub measured: Option<[f64; 2]>,
    /// The scene's limits `[v_max, ω_max in place]`.
    pub limits: Option<[f64; 2]>,
    /// The newest e-stop order.
    pub estop: Option<EStop>,
    /// The last failure of the link to the stack.
    pub error: Option<String>,
}

fn pair(tw: Option<[f64; 2]>) -> String {
    tw.map_or("   –            –".to_string(), |[v, w]| {
        format!("{v:+.2} m/s   {w:+.2} rad/s")
    })
}

/// The view's lines.
pub fn lines(v: &View) -> Vec<Line<'static>> {
    let bold = Style::default().add_modifier(Modifier::BOLD);
    let s = v.status;
    let drive = s.map_or("–", |s| {
        if s.drive == DRIVE_TELEOP {
            "by hand"
        } else {
            "plan"
        }
    });
    let guard = s.map_or("–", |s| guard_text(s.guard));
    let guard_style = match s.map(|s| s.guard) {
        Some(GUARD_STOPPED) => Style::default().fg(Color::Red).add_modifier(Modifier::BOLD),
        Some(GUARD_SLOWING) => Style::default().fg(Color::Yellow),
        _ => Style::default(),
    };
    let engaged = v.estop.is_some_and(|e| e.state == ESTOP_ENGAGED)
        || s.is_some_and(|s| s.state == STATE_ESTOP);
    let (estop, estop_style) = if engaged {
        (
            "ENGAGED",
            Style::default().fg(Color::Red).add_modifier(Modifier::BOLD),
        )
    } else {
        ("released", Style::default())
    };
    let state = s.map_or("no status yet".to_string(), |s| {
        let st = controller_state_text(s.state);
        if s.reason == REASON_NONE {
            st.to_string()
        } else {
            format!("{st}: {}", reason_text(s.reason))
        }
    });
    let hand = if v.sending.is_some() {
        "hand on"
    } else {
        "hand off"
    };
    let mut out = vec![
        Line::from(vec![
            Span::styled(format!("wmr teleop · stack {}", v.stack), bold),
            Span::raw(format!("   {hand} · {} twists sent", v.sent)),
        ]),
        Line::raw(""),
        Line::raw(format!("commanded   {}", pair(v.sending))),
        Line::raw(format!(
            "target      {}   (clipped, guarded)",
            pair(s.map(|s| s.twist_target))
        )),
        Line::raw(format!("reference   {}", pair(s.map(|s| s.twist)))),
        Line::raw(format!("measured    {}", pair(v.measured))),
        Line::raw(format!(
            "limits      {}",
            v.limits
                .map_or("no scene yet".to_string(), |[vm, wm]| format!(
                    "|v| ≤ {vm:.2} m/s, |ω| ≤ {wm:.2} rad/s in place"
                ))
        )),
        Line::raw(""),
        Line::from(vec![
            Span::raw(format!("drive {drive:<8}  guard ")),
            Span::styled(format!("{guard:<14}"), guard_style),
            Span::raw("  e-stop "),
            Span::styled(estop, estop_style),
        ]),
        Line::raw(format!("controller  {state}")),
    ];
    if let Some(e) = &v.error {
        out.push(Line::styled(
            format!("link: {e}"),
            Style::default().fg(Color::Red),
        ));
    }
    out
}

/// The footer of the interactive view.
pub const FOOTER: &str = "↑/w faster · ↓/s slower, backwards · ←/a left · →/d right · space stop · q quit\nhold or repeat a key to drive; let go and the robot comes to rest";

/// Draws the view.
pub fn render(frame: &mut Frame, v: &View) {
    let [body, foot] =
        Layout::vertical([Constraint::Min(1), Constraint::Length(2)]).areas(frame.area());
    frame.render_widget(Paragraph::new(lines(v)), body);
    frame.render_widget(
        Paragraph::new(FOOTER).style(Style::default().fg(Color::DarkGray)),
        foot,
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_gamepad_drives_only_with_the_deadman_held_through_a_dead_zone() {
        // This machine has no input device: the mapping is tested as a unit.
        let m = PadMap::default();
        let mut pad = Pad {
            left: [0.0, 1.0],
            right: [0.5, 0.0],
            ..Pad::default()
        };
        assert_eq!(m.twist(&pad), None, "no deadman, no twist");
        pad.deadman = true;
        let [v, w] = m.twist(&pad).unwrap();
        assert!((v - 0.25).abs() < 1e-12, "half speed without turbo: {v}");
        assert!(
            (w - -0.5 * (0.4 / 0.9)).abs() < 1e-12,
            "right is clockwise: {w}"
        );
        pad.turbo = true;
        pad.left = [0.3, -1.0];
        assert_eq!(
            m.twist(&pad).unwrap()[0],
            -0.5,
            "full stick back with turbo"
        );
        pad.left = [0.0, 0.08];
        pad.right = [-0.05, 0.9];
        assert_eq!(
            m.twist(&pad),
            Some([0.0, 0.0]),
            "inside the dead zone: held still"
        );
        pad.left = [0.0, f64::NAN];
        assert_eq!(
            m.twist(&pad).unwrap()[0],
            0.0,
            "a broken axis reads as centred"
        );
    }

    #[test]
    fn keys_step_the_twist_within_the_limits_and_letting_go_stops_it() {
        let mut s = Stick::new(0.5, 1.0);
        assert_eq!(s.command(0.0), None);
        s.key(Key::Faster, 0.0);
        s.key(Key::Faster, 0.03);
        s.key(Key::Left, 0.06);
        assert_eq!(s.command(0.1), Some([0.1, 0.1]));
        // Held: the terminal repeats the key.
        for i in 0..40 {
            s.key(Key::Faster, 0.1 + 0.03 * i as f64);
        }
        assert_eq!(s.command(1.4), Some([0.5, 0.1]), "stepped to the limit");
        s.key(Key::Stop, 1.5);
        assert_eq!(
            s.command(1.6),
            Some([0.0, 0.0]),
            "space stops, the hand stays on"
        );
        s.key(Key::Slower, 1.7);
        assert_eq!(s.command(1.7 + DEADMAN - 0.01), Some([-0.05, 0.0]));
        assert_eq!(
            s.command(1.7 + DEADMAN + 0.01),
            None,
            "let go: nothing is sent"
        );
        // Pressed again later: from rest, not from where it was.
        s.key(Key::Right, 5.0);
        assert_eq!(s.command(5.0), Some([0.0, -0.1]));
        s.narrow(0.3, 0.05);
        assert_eq!(s.command(5.0), Some([0.0, -0.05]));
    }
}
