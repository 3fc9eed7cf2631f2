//! `wmr topic list | echo | hz`: a running stack's topics, read-only.

use crate::cli::{EchoArgs, HzArgs, TopicArgs, TopicCommand};
use crate::record::codec;
use crate::watch::topics::{self, EchoOptions, HzOptions};
use crate::watch::{self, parse_topic};
use anyhow::{Context, Result, bail};
use std::io::Write;
use std::process::ExitCode;
use wmr_runtime::rt;

/// Runs `wmr topic`.
pub fn run(args: &TopicArgs) -> Result<ExitCode> {
    let r = match &args.command {
        TopicCommand::List { stack, json } => list(stack, *json),
        TopicCommand::Echo(a) => echo(a),
        TopicCommand::Hz(a) => hz(a),
    };
    match r {
        // The reader went away (`| head`): the node has left the stack; end quietly.
        Err(e) if broken_pipe(&e) => Ok(ExitCode::SUCCESS),
        r => r,
    }
}

fn broken_pipe(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
    })
}

fn list(stack: &str, json: bool) -> Result<ExitCode> {
    let joined = watch::join(stack, "wmr-topic")?;
    let rows = topics::list(&joined)?;
    drop(joined);
    let mut out = std::io::stdout().lock();
    if json {
        writeln!(out, "{}", codec::to_string(&rows)?)?;
        return Ok(ExitCode::SUCCESS);
    }
    let names = |v: &[String]| {
        if v.is_empty() {
            "–".to_string()
        } else {
            v.join(", ")
        }
    };
    let table: Vec<[String; 5]> = rows
        .iter()
        .map(|r| {
            let (pubs, subs) = if r.exists {
                (names(&r.publishers), names(&r.subscribers))
            } else {
                ("(no service on this stack)".to_string(), String::new())
            };
            [
                r.topic.to_string(),
                r.service.clone(),
                r.type_name.clone(),
                pubs,
                subs,
            ]
        })
        .collect();
    let header = ["topic", "service", "type", "publishers", "subscribers"].map(String::from);
    let mut width = [0usize; 4];
    for row in std::iter::once(&header).chain(&table) {
        for (w, cell) in width.iter_mut().zip(row) {
            *w = (*w).max(cell.chars().count());
        }
    }
    for row in std::iter::once(&header).chain(&table) {
        let mut line = String::new();
        for (cell, w) in row.iter().zip(width) {
            line += &format!("{cell:<w$}  ");
        }
        line += &row[4];
        writeln!(out, "{}", line.trim_end())?;
    }
    Ok(ExitCode::SUCCESS)
}

fn echo(a: &EchoArgs) -> Result<ExitCode> {
    let topic = parse_topic(&a.topic)?;
    if let Some(r) = a.rate
        && !(r.is_finite() && r > 0.0)
    {
        bail!("--rate {r}: must be a positive number of samples a second");
    }
    watch::check_stack(&a.stack)?;
    let joined = watch::join(&a.stack, "wmr-topic")?;
    rt::install_stop_handler();
    watch::background_thread();
    let mut out = std::io::BufWriter::new(std::io::stdout().lock());
    let opts = EchoOptions {
        rate: a.rate,
        json: a.json,
        count: a.count,
    };
    topics::echo(&joined, topic, opts, &mut out, &rt::stop_requested)?;
    out.flush()?;
    Ok(ExitCode::SUCCESS)
}

fn hz(a: &HzArgs) -> Result<ExitCode> {
    let topic = parse_topic(&a.topic)?;
    if let Some(d) = a.duration
        && !(d.is_finite() && d > 0.0 && d <= 86_400.0)
    {
        bail!("--duration {d}: out of range (expected (0, 86400] s)");
    }
    watch::check_stack(&a.stack)?;
    let joined = watch::join(&a.stack, "wmr-topic")?;
    rt::install_stop_handler();
    watch::background_thread();
    let mut out = std::io::stdout().lock();
    let json = a.json;
    let opts = HzOptions {
        duration: a.duration,
        count: a.count,
    };
    topics::hz(
        &joined,
        topic,
        opts,
        &mut |r| {
            let line = if json {
                codec::to_string(r).context("encoding a report")?
            } else {
                topics::hz_line(r)
            };
            writeln!(out, "{line}")?;
            out.flush()?;
            Ok(())
        },
        &rt::stop_requested,
    )?;
    Ok(ExitCode::SUCCESS)
}
