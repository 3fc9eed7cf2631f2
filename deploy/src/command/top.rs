//! `wmr top`: a terminal view of a running stack, or one snapshot of it (`--once`).

use crate::cli::TopArgs;
use crate::record::codec;
use crate::watch::top::{Collector, Snapshot, collect_for};
use crate::watch::topics::POLL;
use crate::watch::{self, view};
use anyhow::{Context, Result, anyhow};
use ratatui::crossterm::event::{Event, KeyCode, KeyEventKind, KeyModifiers};
use std::io::Write;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use wmr_runtime::rt;

/// How long `--once` watches before it prints.
const ONCE: Duration = Duration::from_secs(1);
/// How often the view is drawn.
const REFRESH: Duration = Duration::from_millis(100);
/// The footer of the interactive view.
const FOOTER: &str = "q or Ctrl-C quits · read-only · refreshed 10 times a second";

/// Runs `wmr top`.
pub fn run(args: &TopArgs) -> Result<ExitCode> {
    watch::check_stack(&args.stack)?;
    if args.once {
        let joined = watch::join(&args.stack, "wmr-top")?;
        let snap = collect_for(&joined, ONCE)?;
        drop(joined);
        let text = if args.json {
            codec::to_string(&snap).context("encoding the snapshot")? + "\n"
        } else {
            view::plain_text(&snap)
        };
        return match std::io::stdout().lock().write_all(text.as_bytes()) {
            Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(ExitCode::SUCCESS),
            r => r.map(|_| ExitCode::SUCCESS).context("writing the snapshot"),
        };
    }
    interactive(&args.stack)
}

/// Restores the terminal however the view ends (the panic hook of `ratatui::try_init`
/// covers a panic).
struct Restore;

impl Drop for Restore {
    fn drop(&mut self) {
        ratatui::restore();
    }
}

/// The view: a collector thread (the stack's node and receivers live on it) hands a
/// snapshot to this thread every 100 ms, which draws it and reads the keys.
fn interactive(stack: &str) -> Result<ExitCode> {
    rt::install_stop_handler();
    let shared: Arc<Mutex<Option<Snapshot>>> = Arc::new(Mutex::new(None));
    let stop = Arc::new(AtomicBool::new(false));
    let (ready_tx, ready_rx) = crossbeam::channel::bounded::<Result<()>>(1);
    let (stack_id, shared_c, stop_c) = (stack.to_string(), shared.clone(), stop.clone());
    let collector = std::thread::Builder::new()
        .name("wmr-top-collector".into())
        .spawn(move || -> Result<()> {
            let joined = match watch::join(&stack_id, "wmr-top") {
                Ok(j) => j,
                Err(e) => {
                    let _ = ready_tx.send(Err(e));
                    return Ok(());
                }
            };
            let mut c = match Collector::new(&joined) {
                Ok(c) => c,
                Err(e) => {
                    let _ = ready_tx.send(Err(e));
                    return Ok(());
                }
            };
            let _ = ready_tx.send(Ok(()));
            watch::background_thread();
            let mut drawn = Instant::now() - REFRESH;
            while !stop_c.load(Ordering::Relaxed) {
                c.poll(false)?;
                c.maybe_roll();
                if drawn.elapsed() >= REFRESH {
                    let snap = c.snapshot();
                    if let Ok(mut s) = shared_c.lock() {
                        *s = Some(snap);
                    }
                    drawn = Instant::now();
                }
                std::thread::sleep(POLL);
            }
            // The receivers before the node.
            drop(c);
            drop(joined);
            Ok(())
        })
        .context("starting the collector thread")?;
    match ready_rx.recv() {
        Ok(Ok(())) => {}
        Ok(Err(e)) => {
            let _ = collector.join();
            return Err(e);
        }
        Err(_) => {
            return Err(match collector.join() {
                Ok(Err(e)) => e,
                _ => anyhow!("the collector thread stopped before it joined the stack"),
            });
        }
    }
    let drawn = draw_loop(&shared, &collector);
    stop.store(true, Ordering::Relaxed);
    let collected = collector
        .join()
        .map_err(|_| anyhow!("the collector thread panicked"))?;
    drawn?;
    collected?;
    Ok(ExitCode::SUCCESS)
}

/// Draws until q, Esc, Ctrl-C, SIGINT/SIGTERM, or the collector stopping.
fn draw_loop(
    shared: &Mutex<Option<Snapshot>>,
    collector: &std::thread::JoinHandle<Result<()>>,
) -> Result<()> {
    let mut terminal = ratatui::try_init()
        .context("the terminal (wmr top needs one; --once prints a snapshot without)")?;
    let _restore = Restore;
    loop {
        if rt::stop_requested() || collector.is_finished() {
            return Ok(());
        }
        let snap = shared.lock().ok().and_then(|s| s.clone());
        terminal
            .draw(|f| match &snap {
                Some(s) => view::render(f, s, Some(FOOTER)),
                None => f.render_widget(
                    ratatui::widgets::Paragraph::new("joining the stack…"),
                    f.area(),
                ),
            })
            .context("drawing")?;
        if let Some(Event::Key(k)) =
            watch::next_terminal_event(REFRESH).context("reading the keyboard")?
            && k.kind == KeyEventKind::Press
        {
            let ctrl_c =
                k.code == KeyCode::Char('c') && k.modifiers.contains(KeyModifiers::CONTROL);
            if ctrl_c
                || matches!(
                    k.code,
                    KeyCode::Char('q') | KeyCode::Char('Q') | KeyCode::Esc
                )
            {
                return Ok(());
            }
        }
    }
}
