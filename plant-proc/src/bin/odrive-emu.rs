//! `odrive-emu`: an emulated ODrive on a pseudo-terminal, to rehearse the ODrive driver
//! without hardware. It speaks the firmware's ASCII protocol subset
//! (`plant_proc::drive::odrive::device`) on the PTY's master side and runs this
//! project's plant model behind it in real time: the same physics and disturbances as
//! plant-proc's simulation, the wheels driven by the torques the driver commands
//! through the mounting (`--axes`, `--signs`, `--gear`, as on the robot). With
//! `--stack` it starts from the stack's plan, runs on the stack's clock, and publishes
//! the ground truth on the stack's `truth` topic, so the launcher's recording and
//! report work unchanged.
//!
//! Faults on demand: `--inject T:KIND` at scenario time T (s): `drop:MS` (no replies
//! for MS ms), `stall:MS` (the drive reads nothing for MS ms, its control loop and
//! watchdog running on; then it answers every request it was sent meanwhile, in order,
//! as the firmware does), `garbage:N` (the next N replies are garbage),
//! `axis-error[:AXIS]` (an axis error, the axis disarms), `unplug` (the device
//! vanishes: the emulator exits).
//!
//! The device's side of the pseudo-terminal is read with `read(2)` itself, non-blocking:
//! what the driver wrote just before it closed its side (its last orders, such as
//! idling the axes) is still read after the hang-up, as a drive receives what was sent
//! before a cable is pulled. `serialport`'s read refuses a hung-up terminal even with
//! data in it, and a poll does not see bytes the kernel has not yet moved across (its
//! buffer work lags on a busy machine); a read takes them in.

use clap::Parser;
use plant_proc::drive::odrive::device::{AXIS_ERROR_MOTOR_FAILED, Device, Shafts};
use plant_proc::{Disturbance, DisturbancePreset, DisturbanceTerm, Plant};
use rustix::event::{PollFd, PollFlags, Timespec, poll};
use rustix::fs::OFlags;
use rustix::io::Errno;
use serialport::SerialPort;
use shared_types::messages::{PlantTruth, RUN_WAIT, RunControl};
use shared_types::params::Params;
use shared_types::trajectory::Trajectory;
use std::io::Write;
use std::os::fd::{AsRawFd, BorrowedFd};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;
use wmr_runtime::boot;
use wmr_runtime::ipc::{Receiver, Sender, Stack, TrajectorySubscriber};
use wmr_runtime::{files, monotonic_now, rt};

/// An emulated ODrive on a pseudo-terminal, with the plant model behind it.
#[derive(Debug, Parser)]
#[command(name = "odrive-emu", version, about)]
struct Cli {
    /// Make a symlink to the device at PATH (replaced if it is a symlink already).
    #[arg(long, value_name = "PATH")]
    link: Option<PathBuf>,
    /// Join this stack: start from its plan, run on its clock, publish `truth`.
    #[arg(long, value_name = "ID")]
    stack: Option<String>,
    /// TOML parameter file (robot, loop, disturbance), as for plant-proc.
    #[arg(long, value_name = "FILE.toml")]
    params: Option<PathBuf>,
    /// The real robot behind the emulated drive, where it differs from --params: the same
    /// format, its values the truth (`[robot]`, `[drive]`, `[sensor]`, `[[payload]]`).
    #[arg(long, value_name = "FILE.toml")]
    plant_params: Option<PathBuf>,
    /// Disturbance torques at the wheels.
    #[arg(long, value_enum, default_value_t = DisturbancePreset::Both)]
    disturbance: DisturbancePreset,
    /// Offset of the start pose from the plan's first sample (m, m, rad).
    #[arg(long, value_name = "DX,DY,DPHI", value_parser = boot::parse_offset, allow_hyphen_values = true)]
    start_offset: Option<[f64; 3]>,
    /// Drive axes of the right and the left wheel, as wired.
    #[arg(long, default_value = "0,1", value_name = "R,L")]
    axes: String,
    /// Mounting sign of the right and the left motor.
    #[arg(
        long,
        default_value = "1,-1",
        value_name = "R,L",
        allow_hyphen_values = true
    )]
    signs: String,
    /// Gear ratio, motor turns per wheel turn.
    #[arg(long, default_value_t = 1.0)]
    gear: f64,
    /// Counts per motor turn of the emulated encoder: positions are reported in whole
    /// counts (0: exact positions).
    #[arg(long, default_value_t = 0, value_name = "N")]
    encoder_cpr: u32,
    /// The motors' torque constant (N m/A) [default: the robot's wheel torque constant
    /// over the gear ratio, so the motors can give the robot's torque limit].
    #[arg(long, value_name = "NM_PER_A")]
    torque_constant: Option<f64>,
    /// A fault at scenario time T (s): T:drop:MS, T:stall:MS, T:garbage:N, T:axis-error[:AXIS], T:unplug.
    #[arg(long, value_name = "T:KIND")]
    inject: Vec<String>,
    /// Write odrive-emu.json (requests, configuration sequence, watchdog expiries) here.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Fault {
    Drop(f64),
    Stall(f64),
    Garbage(u32),
    AxisError(usize),
    Unplug,
}

fn parse_inject(s: &str) -> Result<(f64, Fault), String> {
    let mut it = s.split(':');
    let t: f64 = it
        .next()
        .and_then(|t| t.parse().ok())
        .filter(|t: &f64| t.is_finite() && *t >= 0.0)
        .ok_or_else(|| format!("--inject {s}: expected T:KIND with T a time ≥ 0 (s)"))?;
    let kind = it.next().unwrap_or("");
    let arg = it.next();
    let num = |d: f64| {
        arg.map_or(Some(d), |a| {
            a.parse::<f64>().ok().filter(|v| v.is_finite() && *v >= 0.0)
        })
    };
    let f = match kind {
        "drop" => num(50.0).map(|ms| Fault::Drop(ms * 1e-3)),
        "stall" => num(200.0).map(|ms| Fault::Stall(ms * 1e-3)),
        "garbage" => num(10.0).map(|n| Fault::Garbage(n as u32)),
        "axis-error" => num(0.0)
            .filter(|a| *a <= 1.0)
            .map(|a| Fault::AxisError(a as usize)),
        "unplug" => Some(Fault::Unplug),
        _ => None,
    };
    f.map(|f| (t, f)).ok_or_else(|| {
        format!("--inject {s}: expected drop:MS, stall:MS, garbage:N, axis-error[:AXIS] or unplug")
    })
}

fn pair(s: &str, what: &str) -> Result<[f64; 2], String> {
    let v: Vec<f64> = s.split(',').filter_map(|x| x.trim().parse().ok()).collect();
    match v.as_slice() {
        [a, b] => Ok([*a, *b]),
        _ => Err(format!("--{what} {s}: expected two numbers R,L")),
    }
}

/// The robot behind the drive: the plant model and how its wheels are mounted.
struct Robot {
    plant: Option<Plant>,
    /// Drive axis of each wheel.
    wheel_of_axis: [usize; 2],
    sign: [f64; 2],
    gear: f64,
    /// Encoder counts per motor turn; 0 = exact positions.
    cpr: u32,
}

impl Shafts for Robot {
    fn shaft(&self, axis: usize) -> (f64, f64) {
        let Some(p) = &self.plant else {
            return (0.0, 0.0);
        };
        let w = self.wheel_of_axis[axis];
        let k = self.sign[w] * self.gear / std::f64::consts::TAU;
        let turns = k * p.wheel_angles()[w];
        let turns = match self.cpr {
            0 => turns,
            cpr => (turns * f64::from(cpr)).round() / f64::from(cpr),
        };
        (turns, k * p.wheel_rates()[w])
    }
}

impl Robot {
    /// The wheel torques the motors produce now `[right, left]` (N m).
    fn wheel_torque(&self, device: &Device) -> [f64; 2] {
        let mut tau = [0.0; 2];
        for axis in 0..2 {
            let w = self.wheel_of_axis[axis];
            let (_, vel) = self.shaft(axis);
            tau[w] = self.sign[w] * self.gear * device.axes[axis].torque(vel);
        }
        tau
    }
}

struct StackLink {
    plans: TrajectorySubscriber,
    run_control: Receiver<RunControl>,
    truth: Sender<PlantTruth>,
    _stack: Stack,
}

/// Reads what has arrived on the device's side, without waiting (the descriptor is
/// non-blocking): `None` when nothing has, or the driver's side is closed and all it
/// wrote has been read. A read, unlike a poll, also takes in what the kernel has not
/// yet moved from the driver's side (its buffer work may lag on a busy machine), so it
/// is tried whenever the driver's side has hung up.
fn read_device(fd: BorrowedFd<'_>, buf: &mut [u8]) -> Option<usize> {
    rustix::io::read(fd, buf).ok().filter(|&n| n > 0)
}

/// Writes all of `bytes` to the driver's side, waiting up to 100 ms at a time for room;
/// what does not fit then is dropped (a driver that reads nothing for that long).
fn write_device(fd: BorrowedFd<'_>, mut bytes: &[u8]) {
    while !bytes.is_empty() {
        match rustix::io::write(fd, bytes) {
            Ok(n) if n > 0 => {
                bytes = &bytes[n..];
                continue;
            }
            Err(Errno::WOULDBLOCK) => {}
            _ => return,
        }
        let mut pfd = [PollFd::from_borrowed_fd(fd, PollFlags::OUT)];
        if !matches!(poll(&mut pfd, Some(&millis(100))), Ok(n) if n > 0) {
            return;
        }
    }
}

/// A poll's timeout of `ms` milliseconds.
fn millis(ms: i64) -> Timespec {
    Timespec {
        tv_sec: ms / 1000,
        tv_nsec: (ms % 1000) * 1_000_000,
    }
}

/// Makes `fd` non-blocking.
fn set_nonblocking(fd: BorrowedFd<'_>) -> std::io::Result<()> {
    let flags = rustix::fs::fcntl_getfl(fd)?;
    rustix::fs::fcntl_setfl(fd, flags | OFlags::NONBLOCK)?;
    Ok(())
}

/// Bad input: a one-line message, exit code 2.
#[derive(Debug)]
struct Usage(String);

impl std::fmt::Display for Usage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for Usage {}

fn main() -> ExitCode {
    let cli = boot::parse_args::<Cli>("odrive-emu");
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("odrive-emu: {e:#}");
            if e.downcast_ref::<Usage>().is_some() {
                ExitCode::from(2)
            } else {
                ExitCode::from(1)
            }
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    let checked = check(&cli)?;
    rt::install_stop_handler();
    boot::init_logging();
    let (master, device_path) = open_device(&cli)?;
    let stack = join_stack(&cli)?;
    // SAFETY: the master side stays open until `run` returns, past every use of `fd`.
    let fd = unsafe { BorrowedFd::borrow_raw(master.as_raw_fd()) };
    set_nonblocking(fd)?;
    let mut emu = Emulator::new(&cli, checked, stack, fd);
    emu.serve();
    emu.answer_last_orders();
    if let Some(link) = &cli.link
        && link.is_symlink()
    {
        let _ = std::fs::remove_file(link);
    }
    if let Some(dir) = &cli.out {
        files::write_atomic(
            &dir.join("odrive-emu.json"),
            serde_json::to_string_pretty(&emu.report(&device_path))?.as_bytes(),
        )?;
    }
    if emu.faults.unplugged {
        tracing::warn!("odrive-emu: unplugged");
    }
    Ok(ExitCode::SUCCESS)
}

/// The command line, checked: the faults to inject, the mounting and the parameters.
struct Checked {
    injections: Vec<(f64, Fault)>,
    axes: [f64; 2],
    sign: [f64; 2],
    params: Params,
}

/// Checks the command line and loads the parameters; bad input is a [`Usage`] error.
/// The report's directory is made here, before anything runs, so the report is not
/// lost at the end.
fn check(cli: &Cli) -> anyhow::Result<Checked> {
    let usage = |m: String| -> anyhow::Error { Usage(m).into() };
    let injections: Vec<(f64, Fault)> = cli
        .inject
        .iter()
        .map(|s| parse_inject(s))
        .collect::<Result<_, _>>()
        .map_err(usage)?;
    let axes = pair(&cli.axes, "axes").map_err(usage)?;
    let sign = pair(&cli.signs, "signs").map_err(usage)?;
    if axes[0] == axes[1] || axes.iter().any(|a| *a != 0.0 && *a != 1.0) {
        return Err(usage(format!(
            "--axes {}: expected two different axes, 0,1 or 1,0",
            cli.axes
        )));
    }
    if sign.iter().any(|s| s.abs() != 1.0) {
        return Err(usage(format!(
            "--signs {}: each must be 1 or -1",
            cli.signs
        )));
    }
    if !(cli.gear.is_finite() && cli.gear > 0.0) {
        return Err(usage(format!("--gear {}: must be > 0", cli.gear)));
    }
    if let Some(kt) = cli.torque_constant
        && !(kt.is_finite() && kt > 0.0)
    {
        return Err(usage(format!("--torque-constant {kt}: must be > 0")));
    }
    let params = match &cli.params {
        Some(p) => files::load_params(Some(p.as_path())).map_err(|e| usage(e.to_string()))?,
        None => Params::default(),
    };
    let params = files::load_plant_params(params, cli.plant_params.as_deref())
        .map_err(|e| usage(e.to_string()))?;
    plant_proc::Loads::new(&params.payload).map_err(|e| usage(format!("--params: {e}")))?;
    if let Some(dir) = &cli.out {
        std::fs::create_dir_all(dir).map_err(|e| usage(format!("--out {}: {e}", dir.display())))?;
    }
    Ok(Checked {
        injections,
        axes,
        sign,
        params,
    })
}

/// The pseudo-terminal's master side, and the path of the device the driver opens
/// (printed, and linked at `--link`).
fn open_device(cli: &Cli) -> anyhow::Result<(serialport::TTYPort, String)> {
    let (mut master, slave) = serialport::TTYPort::pair()?;
    // The device lives as long as the master side; the slave side is the driver's to
    // open (exclusively, as it opens a real drive), so the emulator lets go of it.
    master.set_exclusive(false)?;
    let device_path = slave.name().unwrap_or_default();
    drop(slave);
    if let Some(link) = &cli.link {
        if link.is_symlink() {
            std::fs::remove_file(link)?;
        }
        std::os::unix::fs::symlink(&device_path, link)
            .map_err(|e| anyhow::anyhow!("--link {}: {e}", link.display()))?;
    }
    println!("odrive-emu: device {device_path}");
    let _ = std::io::stdout().flush();
    Ok((master, device_path))
}

fn join_stack(cli: &Cli) -> anyhow::Result<Option<StackLink>> {
    let Some(id) = &cli.stack else {
        return Ok(None);
    };
    let s = Stack::join(id, "odrive-emu")?;
    Ok(Some(StackLink {
        plans: s.trajectory_subscriber()?,
        run_control: s.receiver()?,
        truth: s.sender()?,
        _stack: s,
    }))
}

/// The plant that starts from `trajectory`'s first sample (and `--start-offset`).
fn make_plant(cli: &Cli, params: &Params, trajectory: &Trajectory) -> Plant {
    let (mut start, v, w) = trajectory.start_state();
    for (s, o) in start.iter_mut().zip(cli.start_offset.unwrap_or([0.0; 3])) {
        *s += o;
    }
    let d = Disturbance::new(
        cli.disturbance,
        params.disturbance.iter().map(|&t| DisturbanceTerm::from(t)),
    );
    #[allow(clippy::expect_used)]
    Plant::of_params(params, d, start, v, w).expect("payloads checked with the arguments")
}

/// The faults to inject, and those in force.
struct Faults {
    injections: Vec<(f64, Fault)>,
    fired: Vec<bool>,
    drop_until: f64,
    stall_until: f64,
    garbage: u32,
    unplugged: bool,
}

impl Faults {
    /// Fires the injections due at `t`.
    fn fire(&mut self, t: f64, device: &mut Device) {
        for (i, &(at, f)) in self.injections.iter().enumerate() {
            if !self.fired[i] && t >= at {
                self.fired[i] = true;
                tracing::warn!("odrive-emu: injecting {f:?} at t = {t:.3} s");
                match f {
                    Fault::Drop(s) => self.drop_until = t + s,
                    Fault::Stall(s) => self.stall_until = t + s,
                    Fault::Garbage(n) => self.garbage += n,
                    Fault::AxisError(a) => device.inject_axis_error(a, AXIS_ERROR_MOTOR_FAILED),
                    Fault::Unplug => self.unplugged = true,
                }
            }
        }
    }
}

/// The emulated drive at work: the device, the robot behind it, the stack it joined.
struct Emulator<'a> {
    cli: &'a Cli,
    params: Params,
    robot: Robot,
    device: Device,
    stack: Option<StackLink>,
    /// The scenario's epoch (monotonic ns), once known.
    epoch: Option<u64>,
    last_truth_seq: Option<u64>,
    faults: Faults,
    /// What the driver sent during a stall, read later, in order.
    stalled: Vec<u8>,
    replies: Vec<u8>,
    buf: [u8; 4096],
    fd: BorrowedFd<'a>,
}

impl<'a> Emulator<'a> {
    fn new(cli: &'a Cli, checked: Checked, stack: Option<StackLink>, fd: BorrowedFd<'a>) -> Self {
        let Checked {
            injections,
            axes,
            sign,
            params,
        } = checked;
        let mut wheel_of_axis = [0usize; 2];
        wheel_of_axis[axes[0] as usize] = 0;
        wheel_of_axis[axes[1] as usize] = 1;
        let mut robot = Robot {
            plant: None,
            wheel_of_axis,
            sign,
            gear: cli.gear,
            cpr: cli.encoder_cpr,
        };
        if stack.is_none() {
            robot.plant = Some(make_plant(
                cli,
                &params,
                &Trajectory::Figure8(Default::default()),
            ));
        }
        let mut device = Device::default();
        let kt = cli
            .torque_constant
            .unwrap_or(params.robot.torque_constant / cli.gear);
        for a in &mut device.axes {
            a.torque_constant = kt;
            // The motors can give the robot's torque limit at the wheel, and a little more.
            a.current_lim = 1.2 * params.robot.torque_max / (cli.gear * kt);
        }
        let started = monotonic_now().0;
        Emulator {
            cli,
            robot,
            device,
            epoch: stack.is_none().then_some(started),
            stack,
            last_truth_seq: None,
            faults: Faults {
                fired: vec![false; injections.len()],
                injections,
                drop_until: f64::NEG_INFINITY,
                stall_until: f64::NEG_INFINITY,
                garbage: 0,
                unplugged: false,
            },
            params,
            stalled: Vec::with_capacity(1 << 16),
            replies: Vec::with_capacity(4096),
            buf: [0u8; 4096],
            fd,
        }
    }

    /// Serves the driver until a stop is requested or the device is unplugged.
    fn serve(&mut self) {
        while !rt::stop_requested() {
            let mut pfd = [PollFd::from_borrowed_fd(self.fd, PollFlags::IN)];
            let ready = poll(&mut pfd, Some(&millis(1))).unwrap_or(0);
            let revents = pfd[0].revents();
            let now = monotonic_now().0;
            self.follow_stack();
            let t = self
                .epoch
                .map_or(0.0, |e| now.saturating_sub(e) as f64 * 1e-9);
            if self.epoch.is_some() {
                self.advance(t);
                self.faults.fire(t, &mut self.device);
            }
            if self.faults.unplugged {
                break;
            }
            let hung_up = revents.intersects(PollFlags::HUP | PollFlags::ERR);
            let readable = ready > 0 && (revents.contains(PollFlags::IN) || hung_up);
            self.answer(readable, hung_up, t, now);
            self.tick(now);
            self.publish_truth(t, now);
        }
    }

    /// Takes the stack's plan (the plant starts from it) and its epoch, once each.
    fn follow_stack(&mut self) {
        let Some(s) = &self.stack else {
            return;
        };
        if self.robot.plant.is_none()
            && let Ok(Some((_, points))) = s.plans.receive()
            && let Ok(tr) = Trajectory::from_points(&points)
        {
            self.robot.plant = Some(make_plant(self.cli, &self.params, &tr));
        }
        if self.epoch.is_none()
            && let Ok((Some(rc), _)) = s.run_control.receive_latest()
            && rc.state != RUN_WAIT
        {
            self.epoch = Some(rc.epoch_ns);
        }
    }

    /// The physics up to `t` with the torques in force.
    fn advance(&mut self, t: f64) {
        let robot = &mut self.robot;
        let Some(p) = robot.plant.as_ref() else {
            return;
        };
        let t0 = p.time();
        let tau = robot.wheel_torque(&self.device);
        if let Some(p) = robot.plant.as_mut() {
            p.advance(tau, t);
        }
        for axis in 0..2 {
            let (_, vel) = robot.shaft(axis);
            self.device.axes[axis].integrate(vel, (t - t0).max(0.0));
        }
    }

    /// Reads what the driver sent and answers it, as the faults in force allow; a stall
    /// that is over is answered in full.
    fn answer(&mut self, readable: bool, hung_up: bool, t: f64, now: u64) {
        let got = if readable {
            read_device(self.fd, &mut self.buf)
        } else {
            None
        };
        let f = &mut self.faults;
        if let Some(n) = got {
            if t < f.stall_until {
                self.stalled.extend_from_slice(&self.buf[..n]);
            } else {
                self.replies.clear();
                self.device
                    .receive(&self.buf[..n], now, &self.robot, &mut self.replies);
                if t < f.drop_until {
                    self.replies.clear();
                } else if f.garbage > 0 && !self.replies.is_empty() {
                    let lines = self.replies.iter().filter(|&&b| b == b'\n').count() as u32;
                    f.garbage = f.garbage.saturating_sub(lines);
                    self.replies.clear();
                    self.replies.extend_from_slice(b"#\x07~%?garbage@@\r\n");
                }
                write_device(self.fd, &self.replies);
            }
        } else if hung_up {
            // No driver has the device open: nothing to read, wait without spinning.
            std::thread::sleep(Duration::from_millis(1));
        }
        if !self.stalled.is_empty() && t >= f.stall_until {
            // The stall is over: every request sent meanwhile is answered, in order.
            tracing::warn!(
                "odrive-emu: the stall ends at t = {t:.3} s: answering {} bytes of requests",
                self.stalled.len()
            );
            self.replies.clear();
            self.device
                .receive(&self.stalled, now, &self.robot, &mut self.replies);
            self.stalled.clear();
            write_device(self.fd, &self.replies);
        }
    }

    /// The drive's own watchdog.
    fn tick(&mut self, now: u64) {
        let before = self.device.expiries.len();
        self.device.tick(now);
        for e in &self.device.expiries[before..] {
            tracing::warn!(
                "odrive-emu: axis {}: watchdog expired ({:.1} ms without a feed): error 0x800, axis idle",
                e.axis,
                e.unfed_ns as f64 * 1e-6
            );
        }
    }

    /// The ground truth on the stack's `truth` topic, once per control period.
    fn publish_truth(&mut self, t: f64, now: u64) {
        if let (Some(s), Some(p)) = (&self.stack, &self.robot.plant)
            && self.epoch.is_some()
        {
            let seq = (t / self.params.loop_.dt).floor() as u64;
            if self.last_truth_seq != Some(seq) {
                self.last_truth_seq = Some(seq);
                let truth = PlantTruth {
                    seq,
                    ..p.truth(now)
                };
                let _ = s.truth.publish(truth);
            }
        }
    }

    /// What the driver sent before the stop is still answered (its last orders, such
    /// as idling the axes, land in the report): a stall under way ends here, and what
    /// the driver wrote before it closed its side is read after the hang-up.
    fn answer_last_orders(&mut self) {
        if self.faults.unplugged {
            return;
        }
        let now = monotonic_now().0;
        self.replies.clear();
        self.device
            .receive(&self.stalled, now, &self.robot, &mut self.replies);
        while let Some(n) = read_device(self.fd, &mut self.buf) {
            self.device
                .receive(&self.buf[..n], now, &self.robot, &mut self.replies);
        }
        write_device(self.fd, &self.replies);
    }

    /// odrive-emu.json: the requests, the configuration sequence, the watchdog expiries.
    fn report(&self, device_path: &str) -> serde_json::Value {
        let device = &self.device;
        let epoch = self.epoch;
        serde_json::json!({
            "role": "odrive-emu",
            "device": device_path,
            "requests": device.requests,
            "bad_checksums": device.bad_checksums,
            "journal": device.journal().collect::<Vec<_>>(),
            "journal_dropped": device.journal_dropped(),
            "axes": device.axes.iter().map(|a| serde_json::json!({
                "state": a.state,
                "error": a.error,
                "control_mode": a.control_mode,
                "input_torque": a.input_torque,
                "watchdog_enabled": a.watchdog_enabled,
                "watchdog_timeout": a.watchdog_timeout,
            })).collect::<Vec<_>>(),
            "watchdog_expiries": device.expiries.iter().map(|e| serde_json::json!({
                "axis": e.axis,
                "t": epoch.map_or(0.0, |ep| e.at_ns.saturating_sub(ep) as f64 * 1e-9),
                "unfed_ms": e.unfed_ns as f64 * 1e-6,
            })).collect::<Vec<_>>(),
            "unplugged": self.faults.unplugged,
        })
    }
}
#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::params::WmrParams;

    #[test]
    fn the_emulated_encoder_reports_whole_counts_within_half_a_count() {
        let mut plant = Plant::new(
            WmrParams::default(),
            1,
            Disturbance::none(),
            [0.0; 3],
            0.3,
            0.2,
        );
        let robot = |plant: &Plant, cpr: u32| Robot {
            plant: Some(plant.clone()),
            wheel_of_axis: [0, 1],
            sign: [1.0, -1.0],
            gear: 3.0,
            cpr,
        };
        for k in 1..=50 {
            plant.advance([0.3, -0.1], k as f64 * 0.0013);
            for axis in 0..2 {
                let (exact, v_exact) = robot(&plant, 0).shaft(axis);
                let (turns, v) = robot(&plant, 8192).shaft(axis);
                let counts = turns * 8192.0;
                assert!((counts - counts.round()).abs() < 1e-6, "{counts}");
                assert!((turns - exact).abs() <= 0.5 / 8192.0 + 1e-12);
                assert_eq!(v, v_exact);
            }
        }
    }
}
