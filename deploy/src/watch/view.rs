//! Drawing a [`Snapshot`] with ratatui: [`render`] for the terminal, [`plain_text`]
//! for `wmr top --once` (the same frame drawn off-screen, as text).

use super::top::{Counts, ProcessRow, Snapshot};
use super::{Percentiles, human_us};
use ratatui::Frame;
use ratatui::backend::TestBackend;
use ratatui::layout::{Constraint, Layout};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Cell, Paragraph, Row, Table};

/// Width of the plain-text snapshot (columns).
pub const PLAIN_WIDTH: u16 = 132;

const DASH: &str = "–";

fn counts(c: Option<Counts>) -> String {
    c.map_or(DASH.into(), |c| format!("{}/{}", c.last_s, c.since_start))
}

fn triple(p: Option<Percentiles>) -> String {
    p.map_or(DASH.into(), |p| {
        format!("{:.0}/{:.0}/{:.0}", p.p50_us, p.p99_us, p.max_us)
    })
}

fn triple_human(p: Option<Percentiles>) -> String {
    p.map_or(DASH.into(), |p| {
        format!(
            "{}/{}/{}",
            human_us(p.p50_us),
            human_us(p.p99_us),
            human_us(p.max_us)
        )
    })
}

fn process_row(p: &ProcessRow) -> Row<'static> {
    let alive = if p.alive {
        Cell::from("yes").style(Style::default().fg(Color::Green))
    } else {
        Cell::from("NO").style(Style::default().fg(Color::Red).add_modifier(Modifier::BOLD))
    };
    let opt = |v: Option<String>| v.unwrap_or_else(|| DASH.into());
    Row::new(vec![
        Cell::from(p.name.clone()),
        Cell::from(opt(p.pid.map(|x| x.to_string()))),
        alive,
        Cell::from(opt(p.os_state.map(str::to_string))),
        Cell::from(opt(p.cpu_pct.map(|c| format!("{c:.1}")))),
        Cell::from(opt(p.rate_hz.map(|r| format!("{r:.0}")))),
        Cell::from(opt(p.cycles.map(|c| c.to_string()))),
        Cell::from(counts(p.gaps)),
        Cell::from(p.latency_of.unwrap_or(DASH)),
        Cell::from(triple(p.latency_last_s)),
        Cell::from(triple(p.latency_since_start)),
        Cell::from(counts(p.misses)),
    ])
}

/// The lines under the process table: run, controller, plant, tracking, plan, e-stop.
fn detail_lines(s: &Snapshot) -> Vec<Line<'static>> {
    let label = |l: &str| {
        Span::styled(
            format!("{l:<11}"),
            Style::default().add_modifier(Modifier::BOLD),
        )
    };
    let mut lines = Vec::new();
    lines.push(Line::from(Span::styled(
        "latency µs p50/p99/max: sensor tick lag, controller compute · \
         misses: sensor stale samples, controller and plant late commands",
        Style::default().fg(Color::DarkGray),
    )));
    let run = match &s.run {
        Some(r) => format!(
            "{} · {} · t = {} · period {} · {}",
            r.mode,
            r.state,
            s.t.map_or(DASH.into(), |t| format!("{t:.3} s")),
            human_us(r.period_ns as f64 / 1e3),
            if r.cycles == 0 {
                "until stopped".to_string()
            } else {
                format!("{} cycles", r.cycles)
            }
        ),
        None => "no run-control order seen".into(),
    };
    lines.push(Line::from(vec![label("run"), Span::raw(run)]));
    let controller = match &s.controller {
        Some(c) => {
            let style = if c.state_code == shared_types::messages::STATE_TRACKING {
                Style::default().fg(Color::Green)
            } else {
                Style::default()
                    .fg(Color::Yellow)
                    .add_modifier(Modifier::BOLD)
            };
            vec![
                label("controller"),
                Span::styled(format!("{} ({})", c.state, c.reason), style),
                Span::raw(format!(
                    " · plan {} · since the run's start: {} deadline misses, {} samples missed",
                    c.plan_id, c.deadline_misses_run, c.samples_missed_run
                )),
            ]
        }
        None => vec![label("controller"), Span::raw("no status received")],
    };
    lines.push(Line::from(controller));
    if let Some(c) = &s.controller {
        lines.push(Line::from(vec![
            label(""),
            Span::raw(format!(
                "period {} · sample → command {} (p50/p99/max, last second)",
                triple_human(c.period_last_s),
                triple_human(c.sample_to_command_last_s),
            )),
        ]));
    }
    let plant = match &s.plant {
        Some(p) => {
            let faulty = p
                .driver_flags
                .is_some_and(|f| f & shared_types::messages::DRIVER_FAULT_FLAGS != 0);
            let flags_style = if faulty {
                Style::default().fg(Color::Red).add_modifier(Modifier::BOLD)
            } else {
                Style::default()
            };
            vec![
                label("plant"),
                Span::raw("driver flags: "),
                Span::styled(
                    p.driver_flags_text.clone().unwrap_or_else(|| DASH.into()),
                    flags_style,
                ),
                Span::raw(format!(
                    " · command mode: {} · stale reports {} · {}",
                    p.command_mode.unwrap_or(DASH),
                    counts(Some(p.stale_reports)),
                    p.body_velocity
                        .map_or("no ground truth (a real drive)".into(), |[v, w]| {
                            format!("v = {v:.3} m/s, ω = {w:.3} rad/s (ground truth)")
                        })
                )),
            ]
        }
        None => vec![label("plant"), Span::raw("no driver report received")],
    };
    lines.push(Line::from(plant));
    let tracking = match &s.tracking {
        Some(t) => format!(
            "e = ({:+.3} mm, {:+.3} mm, {:+.3} mrad) · max |e| over the last second ({:.3} mm, {:.3} mm, {:.3} mrad)",
            t.error[0] * 1e3,
            t.error[1] * 1e3,
            t.error[2] * 1e3,
            t.max_abs_error_last_s[0] * 1e3,
            t.max_abs_error_last_s[1] * 1e3,
            t.max_abs_error_last_s[2] * 1e3,
        ),
        None => "no controller status received".into(),
    };
    lines.push(Line::from(vec![label("tracking"), Span::raw(tracking)]));
    let mut plan = match s.plan.controller_plan {
        Some(id) => format!("controller follows plan {id}"),
        None => "controller not heard".into(),
    };
    if let Some(p) = &s.plan.planner {
        plan += &format!(
            " · planner: {}, plan {} (goal {}), ends at rest at t = {:.1} s",
            p.state, p.plan_id, p.goal_id, p.end_t
        );
        if !p.reason.is_empty() {
            plan += &format!(" ({})", p.reason);
        }
    }
    if let Some(n) = &s.plan.newest_plan {
        plan += &format!(" · newest plan {}: {} points", n.plan_id, n.points);
    }
    lines.push(Line::from(vec![label("plan"), Span::raw(plan)]));
    let estop = if s.estop.engaged {
        let by = match (s.estop.sender_pid, s.estop.controller_in_estop) {
            (Some(pid), true) => format!("the controller holds it; ordered by pid {pid}"),
            (Some(pid), false) => format!("ordered by pid {pid}"),
            (None, _) => "the controller holds it".into(),
        };
        Span::styled(
            format!("ENGAGED ({by})"),
            Style::default().fg(Color::Red).add_modifier(Modifier::BOLD),
        )
    } else if s.estop.ever_sent {
        Span::raw(format!(
            "released (last order by pid {})",
            s.estop.sender_pid.map_or(DASH.into(), |p| p.to_string())
        ))
    } else {
        Span::raw("released (never engaged)")
    };
    lines.push(Line::from(vec![label("e-stop"), estop]));
    if !s.other_nodes.is_empty() {
        let others: Vec<String> = s
            .other_nodes
            .iter()
            .map(|n| {
                let name = if n.name.is_empty() { "?" } else { &n.name };
                match n.life {
                    super::Life::Alive => name.to_string(),
                    other => format!("{name} ({other:?})").to_lowercase(),
                }
            })
            .collect();
        lines.push(Line::from(vec![
            label("others"),
            Span::raw(others.join(", ")),
        ]));
    }
    lines
}

/// Draws `s` into the frame: a title, the process table, the details and a footer.
pub fn render(frame: &mut Frame, s: &Snapshot, footer: Option<&str>) {
    let details = detail_lines(s);
    let table_height = s.processes.len() as u16 + 1;
    let [title, table, gap, rest, foot] = Layout::vertical([
        Constraint::Length(1),
        Constraint::Length(table_height),
        Constraint::Length(1),
        Constraint::Length(details.len() as u16),
        Constraint::Min(0),
    ])
    .areas(frame.area());
    let alive = s.processes.iter().filter(|p| p.alive).count();
    let title_text = format!(
        "wmr top · stack {} · {alive} of {} processes alive · watching {:.1} s (1 s: the last {:.1} s; all: since then)",
        s.stack,
        s.processes.len(),
        s.watched_s,
        s.window_s
    );
    frame.render_widget(
        Paragraph::new(Line::from(Span::styled(
            title_text,
            Style::default().add_modifier(Modifier::BOLD),
        ))),
        title,
    );
    let header = Row::new(vec![
        "process",
        "pid",
        "alive",
        "state",
        "cpu%",
        "rate/s",
        "cycles",
        "gaps 1s/all",
        "latency",
        "1 s p50/p99/max",
        "all p50/p99/max",
        "misses 1s/all",
    ])
    .style(Style::default().add_modifier(Modifier::BOLD | Modifier::UNDERLINED));
    let widths = [
        Constraint::Length(10),
        Constraint::Length(7),
        Constraint::Length(5),
        Constraint::Length(9),
        Constraint::Length(5),
        Constraint::Length(6),
        Constraint::Length(9),
        Constraint::Length(11),
        Constraint::Length(8),
        Constraint::Length(17),
        Constraint::Length(17),
        Constraint::Length(13),
    ];
    frame.render_widget(
        Table::new(s.processes.iter().map(process_row), widths).header(header),
        table,
    );
    let _ = gap;
    frame.render_widget(Paragraph::new(details), rest);
    if let Some(f) = footer {
        frame.render_widget(
            Paragraph::new(Line::from(Span::styled(
                f.to_string(),
                Style::default().fg(Color::DarkGray),
            ))),
            foot,
        );
    }
}

/// The lines `render` draws on a screen `width` wide, as plain text (right-trimmed).
pub fn plain_lines(s: &Snapshot, width: u16) -> Vec<String> {
    let height = s.processes.len() as u16 + 3 + detail_lines(s).len() as u16;
    let mut terminal = ratatui::Terminal::new(TestBackend::new(width, height))
        .expect("an off-screen terminal cannot fail");
    terminal
        .draw(|f| render(f, s, None))
        .expect("drawing off-screen cannot fail");
    let buffer = terminal.backend().buffer();
    (0..height)
        .map(|y| {
            let line: String = (0..width).map(|x| buffer[(x, y)].symbol()).collect();
            line.trim_end().to_string()
        })
        .collect()
}

/// `wmr top --once`: the snapshot as text, [`PLAIN_WIDTH`] columns, one line per row.
pub fn plain_text(s: &Snapshot) -> String {
    let mut out = String::new();
    for line in plain_lines(s, PLAIN_WIDTH) {
        out.push_str(&line);
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::super::top::*;
    use super::*;

    fn snapshot() -> Snapshot {
        let p = |name: &str, pid: u32| ProcessRow {
            name: name.into(),
            pid: Some(pid),
            node: Some(super::super::Life::Alive),
            alive: name != "plant",
            os_state: Some("sleeping"),
            cpu_pct: Some(3.5),
            ..ProcessRow::default()
        };
        let mut sensor = p("sensor", 102);
        sensor.rate_hz = Some(1000.0);
        sensor.cycles = Some(52_311);
        sensor.gaps = Some(Counts {
            last_s: 0,
            since_start: 3,
        });
        sensor.latency_of = Some("tick lag");
        sensor.latency_last_s = Some(Percentiles {
            count: 1000,
            p50_us: 12.0,
            p99_us: 45.0,
            max_us: 120.0,
        });
        Snapshot {
            stack: "main".into(),
            watched_s: 3.0,
            window_s: 1.0,
            processes: vec![
                p("planner", 101),
                sensor,
                p("controller", 103),
                p("plant", 104),
                p("launcher", 100),
            ],
            tracking: Some(TrackingView {
                error: [0.000_123, -0.000_05, 0.0003],
                max_abs_error_last_s: [0.0002, 0.0001, 0.0005],
                reference: [1.0, 2.0, 0.5],
                measured: [1.0, 2.0, 0.5],
            }),
            estop: EStopView {
                engaged: true,
                ever_sent: true,
                sender_pid: Some(4242),
                controller_in_estop: false,
            },
            ..Snapshot::default()
        }
    }

    /// The rows of an 132 × 20 test backend after one draw.
    fn drawn(s: &Snapshot) -> Vec<String> {
        let mut terminal = ratatui::Terminal::new(TestBackend::new(PLAIN_WIDTH, 20)).unwrap();
        terminal.draw(|f| render(f, s, Some("q quit"))).unwrap();
        let buffer = terminal.backend().buffer().clone();
        (0..20)
            .map(|y| (0..PLAIN_WIDTH).map(|x| buffer[(x, y)].symbol()).collect())
            .collect()
    }

    #[test]
    fn the_view_shows_every_process_the_tracking_line_and_the_estop() {
        let rows = drawn(&snapshot());
        let row_of = |name: &str| {
            rows.iter()
                .find(|r| r.starts_with(name))
                .unwrap_or_else(|| panic!("no row for {name}:\n{}", rows.join("\n")))
                .clone()
        };
        for (name, pid) in [
            ("planner", 101),
            ("sensor", 102),
            ("controller", 103),
            ("plant", 104),
            ("launcher", 100),
        ] {
            let r = row_of(name);
            assert!(r.contains(&pid.to_string()), "{r}");
        }
        let sensor = row_of("sensor");
        assert!(
            sensor.contains("52311") && sensor.contains("0/3"),
            "{sensor}"
        );
        assert!(
            sensor.contains("tick lag") && sensor.contains("12/45/120"),
            "{sensor}"
        );
        assert!(
            row_of("plant").contains("NO"),
            "the dead plant shows: {}",
            row_of("plant")
        );
        assert!(row_of("controller").contains("yes"));
        let tracking = row_of("tracking");
        assert!(
            tracking.contains("e = (+0.123 mm, -0.050 mm, +0.300 mrad)"),
            "{tracking}"
        );
        assert!(
            row_of("e-stop").contains("ENGAGED (ordered by pid 4242)"),
            "{}",
            row_of("e-stop")
        );
        assert!(rows.iter().any(|r| r.trim_end() == "q quit"));
        // The title counts the live ones.
        assert!(
            rows[0].contains("stack main · 4 of 5 processes alive"),
            "{}",
            rows[0]
        );
    }

    #[test]
    fn the_plain_text_is_the_same_view_and_says_when_nothing_was_heard() {
        let mut s = snapshot();
        s.tracking = None;
        s.estop = EStopView::default();
        let text = plain_text(&s);
        for name in ["planner", "sensor", "controller", "plant", "launcher"] {
            assert!(text.lines().any(|l| l.starts_with(name)), "{name}:\n{text}");
        }
        assert!(
            text.contains("tracking   no controller status received"),
            "{text}"
        );
        assert!(
            text.contains("e-stop     released (never engaged)"),
            "{text}"
        );
        assert!(
            text.lines()
                .all(|l| l.chars().count() <= PLAIN_WIDTH as usize)
        );
    }
}
