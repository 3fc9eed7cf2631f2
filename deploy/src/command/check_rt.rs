//! `wmr check-rt`: can this machine hold the stack's 1 kHz loop?
//!
//! Three parts. The **measurement** is cyclictest's: one thread sleeps to absolute
//! deadlines on `CLOCK_MONOTONIC` (`clock_nanosleep(TIMER_ABSTIME)`, the call the
//! sensor's tick uses, with the same 1 ns timer slack), every `--period-us`, and
//! records how late each wake-up is in an HdrHistogram; a deadline already past when
//! the thread wakes is skipped and counted, as cyclictest and the sensor do. While it
//! measures, `/dev/cpu_dma_latency` is held at 0 (cyclictest's default and a run's).
//! The **host checks** read what decides real-time behaviour (kernel preemption
//! model, limits, governor, isolated CPUs, SMT, idle states, timer slack, SCHED_FIFO)
//! and say what to change. The **verdict** holds the wake-up latency against the
//! stack's budget:
//!
//! ```text
//!   tick k-1                plant wakes (lead before tick k)   tick k
//!   |------------------------------|<---- plant_lead_us ---->|
//!   the sensor wakes at its tick (late by L), the controller computes and sends its
//!   command; it must reach the plant before the plant's next wake-up:
//!   L + IPC + compute < period − lead        (900 µs at 1 kHz, lead 100 µs)
//!   and a plant that wakes later than the lead publishes after the tick: the sensor
//!   reads the previous state (a stale report).
//! ```
//!
//! So: wake-ups within the lead at p99.9 and within period − lead at the maximum hold
//! 1 kHz ("yes"); within period − lead at p99.9 but not at the maximum, or beyond the
//! lead at p99.9, the loop runs with occasional stale states or missed deadlines
//! ("marginal"); beyond period − lead at p99.9 (a missed deadline every second or
//! more often) it does not hold ("no").

use crate::cli::CheckRtArgs;
use crate::launch::cpu_latency::{self, CpuDmaLatencyReport};
use anyhow::{Context, Result, bail};
use rustix::process::{Resource, getrlimit};
use serde::{Deserialize, Serialize};
use shared_types::time::Nanos;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use wmr_runtime::latency::LatencyHistogram;
use wmr_runtime::{monotonic_now, rt, sleep_until};

/// The histogram file in `--out`.
pub const HGRM_FILE: &str = "wakeup.hgrm";
/// The report file in `--out`.
pub const REPORT_FILE: &str = "check-rt.json";

/// Wake-up latency figures (ns).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct WakeupLatency {
    /// Wake-ups measured.
    pub count: u64,
    /// Deadlines skipped because the thread woke after them.
    pub missed_periods: u64,
    /// Earliest wake-up past its deadline.
    pub min: u64,
    /// Median.
    pub p50: u64,
    /// 99th percentile.
    pub p99: u64,
    /// 99.9th percentile.
    pub p999: u64,
    /// Latest.
    pub max: u64,
    /// Wake-ups later than the plant's lead (the sensor would read the previous state).
    pub later_than_lead: u64,
    /// Wake-ups later than period − lead (the command would miss its deadline).
    pub later_than_budget: u64,
}

/// How a host check came out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Level {
    /// As a real-time host should be.
    Ok,
    /// Worse wake-ups under load; worth changing.
    Warn,
    /// Stops the stack's real-time settings from working.
    Bad,
    /// Neither good nor bad: what was found.
    Info,
}

impl Level {
    fn word(self) -> &'static str {
        match self {
            Level::Ok => "ok",
            Level::Warn => "warn",
            Level::Bad => "bad",
            Level::Info => "info",
        }
    }
}

/// One host check: what it looked at, what it found, and what to change.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HostCheck {
    /// Its name (`preemption`, `rlimit_rtprio`, ...).
    pub name: String,
    /// What was found.
    pub found: String,
    /// How it came out.
    pub level: Level,
    /// What to change, when anything.
    pub advice: String,
}

/// The answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Answer {
    /// 1 kHz holds with room to spare.
    Yes,
    /// It runs, with occasional stale states or missed deadlines.
    Marginal,
    /// It does not hold.
    No,
}

/// The verdict against the stack's budget.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HostVerdict {
    /// The answer.
    pub answer: Answer,
    /// The plant's lead before the tick (µs), from `[timing] plant_lead_us`.
    pub plant_lead_us: u64,
    /// What the controller has left at the p99.9 wake-up: period − lead − p99.9 (µs).
    pub controller_left_p999_us: f64,
    /// ... and at the latest wake-up (µs; negative: a missed deadline).
    pub controller_left_max_us: f64,
    /// Why, in a sentence.
    pub why: String,
}

/// `wmr check-rt`'s report (`--json`, and `check-rt.json` in `--out`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckRtReport {
    /// The wake-up period (µs).
    pub period_us: u64,
    /// How long it measured (s).
    pub duration_s: f64,
    /// The measuring thread's scheduling: `SCHED_OTHER` or `SCHED_FIFO <prio>`.
    pub policy: String,
    /// The CPU it was pinned to.
    pub cpu: Option<usize>,
    /// Requests of the measuring thread the OS refused.
    pub refused: Vec<String>,
    /// The PM QoS request held while measuring.
    pub cpu_dma_latency: CpuDmaLatencyReport,
    /// How late the wake-ups were (ns).
    pub wakeup_latency_ns: WakeupLatency,
    /// The host checks.
    pub host: Vec<HostCheck>,
    /// The verdict.
    pub verdict: HostVerdict,
    /// The histogram written.
    pub hgrm: PathBuf,
}

/// What the measuring thread is given.
#[derive(Debug, Clone, Copy)]
pub struct Measure {
    /// The period (ns).
    pub period_ns: u64,
    /// How long (ns).
    pub duration_ns: u64,
    /// The plant's lead (ns), for the counts beyond it.
    pub lead_ns: u64,
    /// Its real-time settings.
    pub rt: rt::RtSettings,
}

/// Runs the measurement on a thread of its own; the histogram, the figures and the
/// requests the OS refused.
pub fn measure(m: Measure) -> Result<(LatencyHistogram, WakeupLatency, Vec<String>)> {
    std::thread::Builder::new()
        .name("check-rt".into())
        .spawn(move || {
            let refused = rt::apply(&m.rt);
            let mut hist = LatencyHistogram::new();
            let mut fig = WakeupLatency {
                min: u64::MAX,
                ..Default::default()
            };
            let budget = m.period_ns.saturating_sub(m.lead_ns);
            let start = monotonic_now().0;
            let end = start + m.duration_ns;
            let mut next = start + m.period_ns;
            while next <= end {
                sleep_until(Nanos(next));
                let now = monotonic_now().0;
                let late = now.saturating_sub(next);
                hist.record(late);
                fig.count += 1;
                fig.min = fig.min.min(late);
                fig.later_than_lead += u64::from(late > m.lead_ns);
                fig.later_than_budget += u64::from(late > budget);
                next += m.period_ns;
                // A deadline already gone is skipped, never made up by a burst.
                while next <= now {
                    // Only deadlines within the measurement count as missed.
                    fig.missed_periods += u64::from(next <= end);
                    next += m.period_ns;
                }
            }
            let s = hist.summary();
            fig.min = if fig.count == 0 { 0 } else { fig.min };
            fig.p50 = s.p50;
            fig.p99 = s.p99;
            fig.p999 = s.p999;
            fig.max = s.max;
            (hist, fig, refused)
        })
        .context("cannot start the measuring thread")?
        .join()
        .map_err(|_| anyhow::anyhow!("the measuring thread failed"))
}

/// The verdict for wake-ups `w` at `period_ns` with the plant's lead `lead_us`.
pub fn verdict(w: &WakeupLatency, period_ns: u64, lead_us: u64) -> HostVerdict {
    let us = |ns: u64| ns as f64 / 1e3;
    let budget_us = us(period_ns) - lead_us as f64;
    let left_p999 = budget_us - us(w.p999);
    let left_max = budget_us - us(w.max);
    let (answer, why) = if us(w.p999) > budget_us {
        (
            Answer::No,
            format!(
                "more than 1 in 1000 wake-ups ({:.2} %) is later than period − lead ({budget_us:.0} us): the controller would miss a deadline every second or more often",
                100.0 * w.later_than_budget as f64 / w.count.max(1) as f64
            ),
        )
    } else if us(w.p999) <= lead_us as f64 && left_max >= 0.0 {
        (
            Answer::Yes,
            format!(
                "p99.9 {:.0} us is within the plant's lead ({lead_us} us) and the latest wake-up leaves the controller {left_max:.0} us",
                us(w.p999)
            ),
        )
    } else {
        let frac = |n: u64| 100.0 * n as f64 / w.count.max(1) as f64;
        (
            Answer::Marginal,
            format!(
                "{:.2} % of the wake-ups are later than the plant's lead ({lead_us} us: a stale state) and {:.3} % later than period − lead ({budget_us:.0} us: a missed deadline)",
                frac(w.later_than_lead),
                frac(w.later_than_budget)
            ),
        )
    };
    HostVerdict {
        answer,
        plant_lead_us: lead_us,
        controller_left_p999_us: left_p999,
        controller_left_max_us: left_max,
        why,
    }
}

fn read(path: &str) -> Option<String> {
    std::fs::read_to_string(path)
        .ok()
        .map(|s| s.trim().to_string())
}

fn check(name: &str, found: String, level: Level, advice: &str) -> HostCheck {
    HostCheck {
        name: name.to_string(),
        found,
        level,
        advice: advice.to_string(),
    }
}

fn kernel_version() -> String {
    let u = rustix::system::uname();
    format!(
        "{} {}",
        u.release().to_string_lossy(),
        u.version().to_string_lossy()
    )
}

/// The soft and hard limits; `None` is unlimited.
fn limit(resource: Resource) -> (Option<u64>, Option<u64>) {
    let r = getrlimit(resource);
    (r.current, r.maximum)
}

fn limit_text(v: Option<u64>) -> String {
    v.map_or_else(|| "unlimited".to_string(), |v| v.to_string())
}

/// The host checks; `dma` is what the measurement held.
pub fn host_checks(dma: &CpuDmaLatencyReport, rt_priority: Option<u8>) -> Vec<HostCheck> {
    let root = rustix::process::geteuid().is_root();
    vec![
        preemption(),
        rlimit_rtprio(root),
        rlimit_memlock(root),
        governor(),
        isolated_cpus(),
        smt(),
        cpu_dma_latency(dma),
        timer_slack(),
        sched_fifo(rt_priority),
        rt_throttling(),
    ]
}

/// The kernel's preemption model.
fn preemption() -> HostCheck {
    let version = kernel_version();
    let realtime = read("/sys/kernel/realtime").is_some_and(|s| s == "1");
    let dynamic = read("/sys/kernel/debug/sched/preempt");
    let model = if realtime || version.contains("PREEMPT_RT") {
        "PREEMPT_RT"
    } else if version.contains("PREEMPT_DYNAMIC") {
        "PREEMPT_DYNAMIC"
    } else if version.contains("PREEMPT") {
        "PREEMPT"
    } else {
        "voluntary or none"
    };
    let found = match &dynamic {
        Some(d) => format!("{model} (mode {d}); {version}"),
        None => format!("{model}; {version}"),
    };
    if model == "PREEMPT_RT" {
        check("preemption", found, Level::Ok, "")
    } else {
        check(
            "preemption",
            found,
            Level::Warn,
            "a PREEMPT_RT kernel (Debian: linux-image-rt-amd64) bounds the worst wake-up at tens of us; without it a loaded machine can wake the loop milliseconds late",
        )
    }
}

/// The real-time priority limit.
fn rlimit_rtprio(root: bool) -> HostCheck {
    let (cur, max) = limit(Resource::Rtprio);
    let found = format!("soft {}, hard {}", limit_text(cur), limit_text(max));
    if cur.is_none_or(|c| c >= 80) || root {
        check(
            "rlimit_rtprio",
            if root && cur.is_some_and(|c| c < 80) {
                format!("{found} (root: SCHED_FIFO allowed regardless)")
            } else {
                found
            },
            Level::Ok,
            "",
        )
    } else {
        check(
            "rlimit_rtprio",
            found,
            Level::Bad,
            "run as the service user under wmr@.service (LimitRTPRIO=90), or raise rtprio in /etc/security/limits.d for it",
        )
    }
}

/// The locked-memory limit.
fn rlimit_memlock(root: bool) -> HostCheck {
    let (cur, max) = limit(Resource::Memlock);
    let found = format!("soft {}, hard {}", limit_text(cur), limit_text(max));
    if cur.is_none() || root {
        check("rlimit_memlock", found, Level::Ok, "")
    } else {
        check(
            "rlimit_memlock",
            found,
            Level::Warn,
            "mlockall needs it unlimited: wmr@.service sets LimitMEMLOCK=infinity",
        )
    }
}

/// The CPU frequency governors.
fn governor() -> HostCheck {
    let mut governors: Vec<String> = (0..1024)
        .map_while(|c| {
            read(&format!(
                "/sys/devices/system/cpu/cpu{c}/cpufreq/scaling_governor"
            ))
        })
        .collect();
    governors.dedup();
    if governors.is_empty() {
        check(
            "governor",
            "no cpufreq driver (a VM, or the clock is set by firmware)".into(),
            Level::Info,
            "",
        )
    } else if governors.iter().all(|g| g == "performance") {
        check("governor", governors.join(", "), Level::Ok, "")
    } else {
        check(
            "governor",
            governors.join(", "),
            Level::Warn,
            "cpupower frequency-set -g performance: a CPU ramping up its clock after idle wakes the loop late",
        )
    }
}

/// The CPUs kept off the scheduler's general work.
fn isolated_cpus() -> HostCheck {
    let cmdline = read("/proc/cmdline").unwrap_or_default();
    let param = |key: &str| {
        cmdline
            .split_whitespace()
            .find_map(|w| w.strip_prefix(&format!("{key}=")).map(str::to_string))
    };
    let found: Vec<String> = ["isolcpus", "nohz_full", "rcu_nocbs"]
        .iter()
        .map(|k| format!("{k}={}", param(k).unwrap_or_else(|| "(none)".into())))
        .collect();
    let any = ["isolcpus", "nohz_full", "rcu_nocbs"]
        .iter()
        .any(|k| param(k).is_some());
    check(
        "isolated_cpus",
        found.join(" "),
        if any { Level::Ok } else { Level::Info },
        if any {
            "pin sensor, controller and plant there ([process.*] cpu), or CPUAffinity= in the unit"
        } else {
            "on 4 or more cores: isolcpus=N nohz_full=N rcu_nocbs=N on the kernel command line keeps other work off the loop's CPUs; pin the processes there ([process.*] cpu)"
        },
    )
}

/// Simultaneous multithreading.
fn smt() -> HostCheck {
    let smt = read("/sys/devices/system/cpu/smt/control");
    let active = read("/sys/devices/system/cpu/smt/active");
    match (smt.as_deref(), active.as_deref()) {
        (Some("on"), Some("1")) => check(
            "smt",
            "on".into(),
            Level::Warn,
            "a sibling hardware thread shares the loop's core: nosmt on the kernel command line, or keep the sibling idle",
        ),
        (Some(c), a) => check(
            "smt",
            format!("{c} (active {})", a.unwrap_or("?")),
            Level::Ok,
            "",
        ),
        (None, _) => check(
            "smt",
            "no SMT control (not supported)".into(),
            Level::Ok,
            "",
        ),
    }
}

/// Idle states and the PM QoS device.
fn cpu_dma_latency(dma: &CpuDmaLatencyReport) -> HostCheck {
    let driver =
        read("/sys/devices/system/cpu/cpuidle/current_driver").unwrap_or_else(|| "none".into());
    let found = match (dma.held_us, &dma.refused) {
        (Some(us), _) => format!("held at {us} us while measuring (cpuidle driver {driver})"),
        (None, Some(why)) => format!("not held: {why} (cpuidle driver {driver})"),
        (None, None) => format!("off for this measurement (cpuidle driver {driver})"),
    };
    match (dma.held_us, &dma.refused) {
        (Some(_), _) => check("cpu_dma_latency", found, Level::Ok, ""),
        (None, Some(_)) => check(
            "cpu_dma_latency",
            found,
            Level::Warn,
            "the device is root-only: the udev rule wmr install writes gives the service group access (udevadm trigger)",
        ),
        (None, None) => check(
            "cpu_dma_latency",
            found,
            Level::Info,
            "a run holds [rt] cpu_dma_latency_us (default 0); measure with it to see what the stack gets",
        ),
    }
}

/// This process's timer slack.
fn timer_slack() -> HostCheck {
    let slack = rustix::thread::current_timer_slack().map_or(-1, |s| s as i64);
    check(
        "timer_slack",
        format!("{slack} ns for this process; the measurement and the stack's processes set 1 ns"),
        Level::Ok,
        "",
    )
}

/// SCHED_FIFO, tried on a thread of its own (which then ends).
fn sched_fifo(rt_priority: Option<u8>) -> HostCheck {
    let granted = std::thread::spawn(|| {
        // libc's own call: neither rustix nor nix wraps sched_setscheduler.
        let p = libc::sched_param { sched_priority: 1 };
        // SAFETY: sched_setscheduler on the calling thread with a valid parameter.
        if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &p) } == 0 {
            Ok(())
        } else {
            Err(std::io::Error::last_os_error())
        }
    })
    .join()
    .unwrap_or_else(|_| Err(std::io::Error::other("the trial thread failed")));
    match granted {
        Ok(()) => check(
            "sched_fifo",
            format!(
                "granted{}",
                rt_priority.map_or(String::new(), |p| format!(" (measured at priority {p})"))
            ),
            Level::Ok,
            "",
        ),
        Err(e) => check(
            "sched_fifo",
            format!("refused: {e}"),
            Level::Bad,
            "[process.*] rt_priority needs RLIMIT_RTPRIO (LimitRTPRIO= in wmr@.service) or CAP_SYS_NICE; never RestrictRealtime=yes",
        ),
    }
}

/// RT throttling.
fn rt_throttling() -> HostCheck {
    let runtime = read("/proc/sys/kernel/sched_rt_runtime_us").unwrap_or_else(|| "?".into());
    let period = read("/proc/sys/kernel/sched_rt_period_us").unwrap_or_else(|| "?".into());
    check(
        "rt_throttling",
        format!("SCHED_FIFO may use {runtime} of every {period} us"),
        Level::Info,
        "keep it: it stops a runaway real-time process from freezing the machine",
    )
}

/// Runs `wmr check-rt`.
pub fn run(args: &CheckRtArgs) -> Result<ExitCode> {
    if !(args.duration.is_finite() && (0.1..=3600.0).contains(&args.duration)) {
        bail!(
            "--duration {}: out of range (expected 0.1 to 3600 s)",
            args.duration
        );
    }
    if let Some(cpu) = args.cpu {
        // libc's own call: rustix has no sysconf (and available_parallelism counts the
        // CPUs this process may use, not those the machine has).
        // SAFETY: sysconf has no preconditions.
        let n = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_CONF) }.max(1) as usize;
        if cpu >= n.min(rt::CPU_SETSIZE) {
            bail!("--cpu {cpu}: this machine has CPUs 0 to {}", n - 1);
        }
    }
    let (cfg, _) = crate::launch::config::load_config(args.config.as_deref())?;
    let lead_us = cfg.timing.plant_lead_us;
    crate::files::create_out_dir(&args.out)?;
    let (hold, dma) = cpu_latency::hold(args.cpu_dma_latency, Path::new(cpu_latency::DEVICE));
    if !args.json {
        crate::errln!(
            "wmr check-rt: measuring {} s of wake-ups every {} us ({}) ...",
            args.duration,
            args.period_us,
            args.rt_priority
                .map_or("SCHED_OTHER".to_string(), |p| format!("SCHED_FIFO {p}"))
        );
    }
    let m = Measure {
        period_ns: args.period_us * 1000,
        duration_ns: (args.duration * 1e9) as u64,
        lead_ns: lead_us * 1000,
        rt: rt::RtSettings {
            fifo_priority: args.rt_priority,
            mlockall: false,
            cpu: args.cpu,
        },
    };
    let (hist, wake, refused) = measure(m)?;
    drop(hold);
    let hgrm = args.out.join(HGRM_FILE);
    crate::files::write_atomic(&hgrm, hist.to_hgrm().as_bytes())?;
    let report = CheckRtReport {
        period_us: args.period_us,
        duration_s: args.duration,
        policy: args
            .rt_priority
            .map_or("SCHED_OTHER".to_string(), |p| format!("SCHED_FIFO {p}")),
        cpu: args.cpu,
        refused,
        host: host_checks(&dma, args.rt_priority),
        cpu_dma_latency: dma,
        wakeup_latency_ns: wake,
        verdict: verdict(&wake, m.period_ns, lead_us),
        hgrm,
    };
    let text = serde_json::to_string_pretty(&report).context(REPORT_FILE)?;
    crate::files::write_atomic(&args.out.join(REPORT_FILE), text.as_bytes())?;
    if args.json {
        crate::outln!("{text}");
    } else {
        print_report(&report, &args.out);
    }
    Ok(ExitCode::from(match report.verdict.answer {
        Answer::Yes => 0,
        Answer::Marginal | Answer::No => 1,
    }))
}

fn print_report(r: &CheckRtReport, out: &Path) {
    let w = &r.wakeup_latency_ns;
    let us = |ns: u64| ns as f64 / 1e3;
    for note in &r.refused {
        crate::outln!("refused: {note}");
    }
    crate::outln!(
        "wake-up latency [us], every {} us for {} s, {}{}",
        r.period_us,
        r.duration_s,
        r.policy,
        r.cpu.map_or(String::new(), |c| format!(", cpu {c}"))
    );
    crate::outln!("      count  missed      min      p50      p99    p99.9      max");
    crate::outln!(
        "  {:>9} {:>7} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>8.1}",
        w.count,
        w.missed_periods,
        us(w.min),
        us(w.p50),
        us(w.p99),
        us(w.p999),
        us(w.max)
    );
    crate::outln!();
    crate::outln!("host");
    for c in &r.host {
        crate::outln!("  {:<5} {:<16} {}", c.level.word(), c.name, c.found);
        if !c.advice.is_empty() && matches!(c.level, Level::Warn | Level::Bad) {
            crate::outln!("        {:<16} -> {}", "", c.advice);
        }
    }
    crate::outln!();
    let v = &r.verdict;
    crate::outln!(
        "verdict: {} -- {}",
        match v.answer {
            Answer::Yes => "yes, 1 kHz holds",
            Answer::Marginal => "marginal",
            Answer::No => "no",
        },
        v.why
    );
    crate::outln!(
        "  the controller is left {:.0} us at the p99.9 wake-up and {:.0} us at the latest (period - plant lead {} us - wake-up)",
        v.controller_left_p999_us,
        v.controller_left_max_us,
        v.plant_lead_us
    );
    if v.answer != Answer::Yes {
        crate::outln!(
            "  what helps, most first: a PREEMPT_RT kernel; isolcpus/nohz_full for the loop's CPUs; cpu_dma_latency held (the default); the performance governor; no SMT sibling; SCHED_FIFO for sensor, controller and plant pinned to different CPUs (measure with `wmr bench --with-rt`)"
        );
    }
    crate::outln!("wrote {}", r.hgrm.display());
    crate::outln!("wrote {}", out.join(REPORT_FILE).display());
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wake(p999_us: u64, max_us: u64, p99_us: u64) -> WakeupLatency {
        WakeupLatency {
            count: 1000,
            p99: p99_us * 1000,
            p999: p999_us * 1000,
            max: max_us * 1000,
            ..Default::default()
        }
    }

    #[test]
    fn the_verdict_follows_the_budget() {
        let ms = 1_000_000;
        assert_eq!(verdict(&wake(50, 200, 30), ms, 100).answer, Answer::Yes);
        assert_eq!(
            verdict(&wake(150, 200, 60), ms, 100).answer,
            Answer::Marginal
        );
        assert_eq!(
            verdict(&wake(50, 1500, 30), ms, 100).answer,
            Answer::Marginal
        );
        assert_eq!(verdict(&wake(2000, 3000, 950), ms, 100).answer, Answer::No);
        assert_eq!(verdict(&wake(2000, 3000, 60), ms, 100).answer, Answer::No);
        let v = verdict(&wake(50, 200, 30), ms, 100);
        assert!((v.controller_left_p999_us - 850.0).abs() < 1e-9);
        assert!((v.controller_left_max_us - 700.0).abs() < 1e-9);
    }

    #[test]
    fn a_short_measurement_counts_every_period() {
        let m = Measure {
            period_ns: 1_000_000,
            duration_ns: 100_000_000,
            lead_ns: 100_000,
            rt: rt::RtSettings::default(),
        };
        let (hist, w, _) = measure(m).unwrap();
        assert_eq!(w.count, hist.count());
        assert_eq!(w.count + w.missed_periods, 100);
        assert!(w.min <= w.p50 && w.p50 <= w.p99 && w.p99 <= w.max);
    }
}
