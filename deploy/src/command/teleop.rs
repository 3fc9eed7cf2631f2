//! `wmr teleop`: drive a running stack by hand from the terminal (docs/teleop.md).
//!
//! A link thread is the stack's node (`wmr-teleop-<pid>`): it sends the held twist
//! every [`PERIOD`] through the operator door, one zero twist when the hand comes off,
//! and reads the controller's status, the sensor and the layout's scene for the view.
//! The main thread draws and reads the keys. The terminal is restored however the
//! view ends (q, Esc, Ctrl-C, SIGTERM, a panic), and a zero twist goes out first.

use crate::cli::TeleopArgs;
use crate::watch::teleop::{Key, Stick, View, render};
use crate::watch::{self};
use anyhow::{Context, Result, anyhow};
use ratatui::crossterm::event::{Event, KeyCode, KeyEventKind, KeyModifiers};
use shared_types::messages::*;
use shared_types::services::Role;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use wmr_operator::{Door, TwistSender};
use wmr_runtime::rt;

/// How often the held twist is sent (s): 20 Hz, well inside the controller's timeout.
pub const PERIOD: Duration = Duration::from_millis(50);
/// How often the view is drawn.
const REFRESH: Duration = Duration::from_millis(50);
/// How long the stack's controller may be gone before the view leaves the stack.
const STACK_GONE: Duration = Duration::from_secs(3);

/// Runs `wmr teleop`.
pub fn run(args: &TeleopArgs) -> Result<ExitCode> {
    watch::check_stack(&args.stack)?;
    rt::install_stop_handler();
    let start = Instant::now();
    let stick = Arc::new(Mutex::new(Stick::new(args.max_speed, args.max_turn)));
    let view = Arc::new(Mutex::new(View {
        stack: args.stack.clone(),
        ..View::default()
    }));
    let quit = Arc::new(AtomicBool::new(false));
    let (ready_tx, ready_rx) = crossbeam::channel::bounded::<Result<()>>(1);
    let link = {
        let (stack, stick, view, quit) = (
            args.stack.clone(),
            stick.clone(),
            view.clone(),
            quit.clone(),
        );
        std::thread::Builder::new()
            .name("wmr-teleop-link".into())
            .spawn(move || link(&stack, start, &stick, &view, &quit, ready_tx))
            .context("starting the link thread")?
    };
    match ready_rx.recv() {
        Ok(Ok(())) => {}
        Ok(Err(e)) => {
            let _ = link.join();
            return Err(e);
        }
        Err(_) => {
            return Err(match link.join() {
                Ok(Err(e)) => e,
                _ => anyhow!("the link thread stopped before it joined the stack"),
            });
        }
    }
    let drawn = draw_loop(start, &stick, &view, &link);
    quit.store(true, Ordering::Relaxed);
    let linked = link
        .join()
        .map_err(|_| anyhow!("the link thread panicked"))?;
    drawn?;
    linked?;
    Ok(ExitCode::SUCCESS)
}

/// The stack's side: sends the held twist, reads what the view shows.
fn link(
    stack: &str,
    start: Instant,
    stick: &Mutex<Stick>,
    view: &Mutex<View>,
    quit: &AtomicBool,
    ready: crossbeam::channel::Sender<Result<()>>,
) -> Result<()> {
    let joined = match watch::join(stack, "wmr-teleop") {
        Ok(j) => j,
        Err(e) => {
            let _ = ready.send(Err(e));
            return Ok(());
        }
    };
    let node = joined.stack();
    let ports = (|| -> Result<_> {
        Ok((
            TwistSender::new(node, Door::Cli, TWIST_SOURCE_TERMINAL)?,
            node.quiet_receiver::<ControllerStatus>()?,
            node.quiet_receiver::<SensorSample>()?,
            node.quiet_receiver::<EStop>()?,
            node.scene_subscriber()?,
        ))
    })();
    let (mut twists, status, sensor, estop, scenes) = match ports {
        Ok(p) => p,
        Err(e) => {
            let _ = ready.send(Err(e));
            return Ok(());
        }
    };
    let _ = ready.send(Ok(()));
    let mut driving = false;
    let mut result = Ok(());
    // The controller last seen alive: a stack that stopped is left, not driven on.
    let mut alive_at = Instant::now();
    let mut checked = Instant::now();
    loop {
        if checked.elapsed() >= Duration::from_secs(1) {
            checked = Instant::now();
            if wmr_runtime::ipc::node_alive(stack, Role::Controller.name()).unwrap_or(true) {
                alive_at = checked;
            } else if alive_at.elapsed() >= STACK_GONE {
                result = Err(anyhow!(
                    "--stack {stack}: its controller is gone (the stack stopped)"
                ));
                break;
            }
        }
        let now = start.elapsed().as_secs_f64();
        let stopping = quit.load(Ordering::Relaxed);
        let command = if stopping {
            None
        } else {
            stick.lock().ok().and_then(|s| s.command(now))
        };
        // The held twist, or one zero twist when the hand comes off.
        let sent = match command {
            Some([v, w]) => Some(twists.send(v, w)),
            None if driving => Some(twists.send(0.0, 0.0)),
            None => None,
        };
        driving = command.is_some();
        let mut error = match sent {
            Some(Err(e)) => Some(format!("{e:#}")),
            _ => None,
        };
        if stopping {
            if let Some(e) = error {
                result = Err(anyhow!("sending the last zero twist: {e}"));
            }
            break;
        }
        let read = || -> Result<()> {
            let scene = scenes.receive()?;
            let st = status.receive_latest()?.0;
            let s = sensor.receive_latest()?.0;
            let e = estop.receive_latest()?.0;
            let limits = scene.map(|(h, _)| [h.v_max, h.omega_max]);
            if let (Some([vm, wm]), Ok(mut k)) = (limits, stick.lock()) {
                k.narrow(vm, wm);
            }
            if let Ok(mut v) = view.lock() {
                v.sending = command;
                v.sent = twists.sent();
                v.status = st.or(v.status);
                v.measured = s
                    .map(|s| {
                        let (sn, cs) = s.pose[2].sin_cos();
                        [s.velocity[0] * cs + s.velocity[1] * sn, s.velocity[2]]
                    })
                    .or(v.measured);
                v.limits = limits.or(v.limits);
                v.estop = e.or(v.estop);
            }
            Ok(())
        };
        if let Err(e) = read() {
            error = Some(format!("{e:#}"));
        }
        if let Ok(mut v) = view.lock() {
            v.error = error;
        }
        std::thread::sleep(PERIOD);
    }
    drop(twists);
    drop(joined);
    result
}

/// Restores the terminal however the view ends.
struct Restore;

impl Drop for Restore {
    fn drop(&mut self) {
        ratatui::restore();
    }
}

fn key_of(code: KeyCode, modifiers: KeyModifiers) -> Option<Key> {
    Some(match code {
        KeyCode::Char('c') if modifiers.contains(KeyModifiers::CONTROL) => Key::Quit,
        KeyCode::Up | KeyCode::Char('w') | KeyCode::Char('W') => Key::Faster,
        KeyCode::Down | KeyCode::Char('s') | KeyCode::Char('S') => Key::Slower,
        KeyCode::Left | KeyCode::Char('a') | KeyCode::Char('A') => Key::Left,
        KeyCode::Right | KeyCode::Char('d') | KeyCode::Char('D') => Key::Right,
        KeyCode::Char(' ') => Key::Stop,
        KeyCode::Char('q') | KeyCode::Char('Q') | KeyCode::Esc => Key::Quit,
        _ => return None,
    })
}

/// Draws until q, Esc, Ctrl-C, SIGINT/SIGTERM, or the link stopping.
fn draw_loop(
    start: Instant,
    stick: &Mutex<Stick>,
    view: &Mutex<View>,
    link: &std::thread::JoinHandle<Result<()>>,
) -> Result<()> {
    let mut terminal =
        ratatui::try_init().context("the terminal (wmr teleop needs one, as over SSH)")?;
    let _restore = Restore;
    loop {
        if rt::stop_requested() || link.is_finished() {
            return Ok(());
        }
        let shown = view.lock().ok().map(|v| v.clone()).unwrap_or_default();
        terminal.draw(|f| render(f, &shown)).context("drawing")?;
        if let Some(Event::Key(k)) =
            watch::next_terminal_event(REFRESH).context("reading the keyboard")?
            && k.kind != KeyEventKind::Release
            && let Some(key) = key_of(k.code, k.modifiers)
        {
            if key == Key::Quit {
                return Ok(());
            }
            if let Ok(mut s) = stick.lock() {
                s.key(key, start.elapsed().as_secs_f64());
            }
        }
    }
}
