//! Hostile input ("Safety and faults", item 5). Every file and flag that `wmr sim`,
//! `wmr table`, `wmr plan`, `wmr run --config` and the four process binaries read is
//! given something broken: a file that is missing, a directory, a device or a FIFO,
//! unreadable or huge, not UTF-8, malformed, with unknown keys, wrong types, NaN, inf,
//! negative or zero values, an absurd duration or wait, limits so low that a plan would
//! never end, a CPU outside the CPU set, or an output that cannot be written. Each row of
//! the tables must end with exit code 2 and exactly one line on stderr naming the source
//! (file or flag, or a config and its key) and the problem: no panic, no backtrace,
//! nothing on stdout and nothing written to the output directory.
//!
//! Then the parsers are fuzzed through the library APIs, from a fixed seed: arbitrary
//! bytes, and the shipped files (and a CSV the library writes) with bytes flipped,
//! inserted, deleted and duplicated. Each must return `Ok` or an error whose message is
//! one non-empty line, and never panic.
//!
//! `cli.rs` and `plan.rs` hold the first rows written (flag values, CSV header and
//! order, the basic range errors, an unknown layout key); they are not repeated here.
//! The tables are kept one row a line (`#[rustfmt::skip]`), so each reads as a table.

use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, RngSeed, TestCaseError, TestRunner};
use std::collections::BTreeSet;
use std::ffi::OsString;
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use wmr_tests::prelude::{
    CSV_HEADER, MAX_MAP_BYTES, MAX_PARAMS_BYTES, MAX_TRAJECTORY_BYTES, TempDir, bin, end, layouts,
    stack_id,
};

// ---------------------------------------------------------------------------------
// The table runner
// ---------------------------------------------------------------------------------

/// A run that has not ended by then is a failure (and is stopped): validation errors
/// come in milliseconds, so only a row that got past validation can take this long.
const ROW_TIMEOUT: Duration = Duration::from_secs(60);
/// Address-space limit of every child, so a reader that takes in a huge file instead
/// of refusing it fails its row instead of exhausting the machine.
const CHILD_MEMORY: u64 = 1 << 30;

/// One hostile invocation and what its one-line error must contain.
struct Row {
    bin: &'static str,
    args: Vec<String>,
    /// The file or flag the message must name.
    source: String,
    /// What the message must say about it.
    problem: String,
    /// A directory the run must not create or, if it exists, add to.
    out: PathBuf,
}

fn row(bin: &'static str, args: &[&str], source: &str, problem: &str, out: &Path) -> Row {
    Row {
        bin,
        args: args.iter().map(|s| s.to_string()).collect(),
        source: source.to_string(),
        problem: problem.to_string(),
        out: out.to_path_buf(),
    }
}

struct Outcome {
    code: Option<i32>,
    signal: Option<i32>,
    stdout: String,
    stderr: String,
    timed_out: bool,
}

/// Runs `binary` in `cwd` with a memory limit and a timeout (SIGTERM, then SIGKILL);
/// stdout and stderr go to files named after `tag`, so a chatty child never blocks.
fn run_bounded(binary: &Path, args: &[String], cwd: &Path, tag: &str) -> Outcome {
    let out_file = cwd.join(format!(".{tag}.stdout"));
    let err_file = cwd.join(format!(".{tag}.stderr"));
    let mut cmd = Command::new(binary);
    cmd.args(args)
        .current_dir(cwd)
        .env_remove("RUST_BACKTRACE")
        .env_remove("RUST_LIB_BACKTRACE")
        .env_remove("RUST_LOG")
        .stdin(Stdio::null())
        .stdout(std::fs::File::create(&out_file).expect("stdout file"))
        .stderr(std::fs::File::create(&err_file).expect("stderr file"));
    // SAFETY: setrlimit is async-signal-safe and changes only the child.
    unsafe {
        cmd.pre_exec(|| {
            let lim = libc::rlimit {
                rlim_cur: CHILD_MEMORY as libc::rlim_t,
                rlim_max: CHILD_MEMORY as libc::rlim_t,
            };
            libc::setrlimit(libc::RLIMIT_AS, &lim);
            Ok(())
        });
    }
    let mut child = cmd.spawn().expect("spawn");
    let started = Instant::now();
    let mut timed_out = false;
    let status = loop {
        if let Some(st) = child.try_wait().expect("wait") {
            break st;
        }
        if started.elapsed() > ROW_TIMEOUT {
            timed_out = true;
            break end(&mut child, libc::SIGTERM, Duration::from_secs(5)).expect("wait");
        }
        std::thread::sleep(Duration::from_millis(2));
    };
    let read = |p: &Path| String::from_utf8_lossy(&std::fs::read(p).unwrap_or_default()).into();
    let o = Outcome {
        code: status.code(),
        signal: status.signal(),
        stdout: read(&out_file),
        stderr: read(&err_file),
        timed_out,
    };
    let _ = std::fs::remove_file(out_file);
    let _ = std::fs::remove_file(err_file);
    o
}

/// The names in `dir`, or `None` if it does not exist.
fn listing(dir: &Path) -> Option<BTreeSet<OsString>> {
    let entries = std::fs::read_dir(dir).ok()?;
    Some(entries.flatten().map(|e| e.file_name()).collect())
}

/// Everything wrong with `o` as the outcome of `r` (empty when the row passes);
/// `before` is the listing of `r.out` before the run.
fn judge(r: &Row, o: &Outcome, before: &Option<BTreeSet<OsString>>) -> Vec<String> {
    let mut bad = Vec::new();
    let err = &o.stderr;
    if o.timed_out {
        bad.push(format!("still running after {} s", ROW_TIMEOUT.as_secs()));
    }
    if o.code != Some(2) {
        bad.push(format!(
            "exit code {:?} (signal {:?}), not 2",
            o.code, o.signal
        ));
    }
    let body = err.strip_suffix('\n').unwrap_or(err);
    if body.is_empty() || body.contains(['\n', '\r']) {
        bad.push("stderr is not exactly one line".into());
    }
    if !err.starts_with(&format!("{}: ", r.bin)) {
        bad.push(format!("stderr does not start with '{}: '", r.bin));
    }
    if !err.contains(&r.source) {
        bad.push(format!("does not name the source {:?}", r.source));
    }
    if !err.contains(&r.problem) {
        bad.push(format!("does not say {:?}", r.problem));
    }
    for marker in [
        "panicked",
        "RUST_BACKTRACE",
        "stack backtrace",
        "(expected one of: )",
    ] {
        if err.contains(marker) {
            bad.push(format!("stderr contains {marker:?}"));
        }
    }
    if !o.stdout.is_empty() {
        bad.push(format!("wrote to stdout: {:?}", o.stdout));
    }
    match (before, listing(&r.out)) {
        (None, Some(_)) => bad.push(format!("created {}", r.out.display())),
        (Some(old), Some(new)) if new != *old => {
            let added: Vec<_> = new.difference(old).collect();
            bad.push(format!("wrote {added:?} into {}", r.out.display()));
        }
        _ => {}
    }
    bad
}

/// Runs every row (two at a time, for the two cores) and fails with a list of every
/// row that broke a rule, so one run shows all of them.
fn run_table(name: &str, rows: Vec<Row>, cwd: &Path) {
    use std::sync::Mutex;
    use std::sync::atomic::{AtomicUsize, Ordering};
    assert!(!rows.is_empty());
    let next = AtomicUsize::new(0);
    let failures = Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for _ in 0..2 {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(r) = rows.get(i) else { break };
                    let before = listing(&r.out);
                    let o = run_bounded(&bin(r.bin), &r.args, cwd, &format!("{name}-{i}"));
                    let bad = judge(r, &o, &before);
                    if !bad.is_empty() {
                        let stderr: String = o.stderr.chars().take(600).collect();
                        let args = r.args.join(" ");
                        failures.lock().unwrap().push(format!(
                            "row {i}: {} {args}\n    {}\n    stderr: {stderr:?}",
                            r.bin,
                            bad.join("; ")
                        ));
                    }
                }
            });
        }
    });
    let mut failures = failures.into_inner().unwrap();
    failures.sort();
    println!("{name}: {} rows", rows.len());
    assert!(
        failures.is_empty(),
        "{name}: {} of {} rows failed:\n{}",
        failures.len(),
        rows.len(),
        failures.join("\n")
    );
}

// ---------------------------------------------------------------------------------
// Hostile files
// ---------------------------------------------------------------------------------

/// A scratch directory of hostile files; every path it hands out is absolute.
struct Files {
    dir: TempDir,
}

impl Files {
    fn new(tag: &str) -> Self {
        Files {
            dir: TempDir::new(tag),
        }
    }

    /// A path in the scratch directory (nothing is created).
    fn at(&self, name: &str) -> String {
        self.dir.join(name).display().to_string()
    }

    fn write(&self, name: &str, bytes: impl AsRef<[u8]>) -> String {
        std::fs::write(self.dir.join(name), bytes).unwrap();
        self.at(name)
    }

    fn mkdir(&self, name: &str) -> String {
        std::fs::create_dir_all(self.dir.join(name)).unwrap();
        self.at(name)
    }

    /// A sparse file of `len` bytes: it takes no disk, but its size is what a reader
    /// sees, and a reader that does not check it reads `len` zero bytes.
    fn sparse(&self, name: &str, len: u64) -> String {
        let f = std::fs::File::create(self.dir.join(name)).unwrap();
        f.set_len(len).unwrap();
        self.at(name)
    }

    /// A symlink to itself: opening it fails with ELOOP, for root too.
    fn symlink_loop(&self, name: &str) -> String {
        let p = self.dir.join(name);
        std::os::unix::fs::symlink(&p, &p).unwrap();
        self.at(name)
    }

    /// An output directory (not created).
    fn out(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    /// A named pipe: opening it for reading blocks until a writer comes, so a reader
    /// must refuse it from its metadata.
    fn fifo(&self, name: &str) -> String {
        let p = std::ffi::CString::new(self.at(name)).unwrap();
        // SAFETY: a valid NUL-terminated path; mkfifo has no other preconditions.
        assert_eq!(
            unsafe { libc::mkfifo(p.as_ptr(), 0o600) },
            0,
            "mkfifo {name}"
        );
        self.at(name)
    }
}

/// Paths that cannot be read as an `ext` file at all, each with the problem it must
/// be refused for; the huge one is a sparse file above `limit` (and at least 200 MB).
/// Every reader is the shared size-limited one of wmr_runtime::files, so each is
/// refused in the same words. /dev/zero (size 0, endless) and a FIFO (blocks) must be
/// refused without being read. Tests run as root, who can read a file without read
/// permission, so the rows that fail in the OS stand in for it (a symlink loop, a path
/// through a regular file, and /proc/self/mem, which is a regular file whose first
/// read fails with EIO); a mode-000 file is added when not root.
fn unreadable(f: &Files, ext: &str, limit: u64) -> Vec<(String, &'static str)> {
    let plain = f.write(&format!("plain-{ext}"), "not a directory\n");
    let mut v = vec![
        (f.at(&format!("absent.{ext}")), "cannot read"),
        (f.mkdir(&format!("dir.{ext}")), "not a regular file"),
        ("/dev/zero".to_string(), "not a regular file"),
        (f.fifo(&format!("fifo.{ext}")), "not a regular file"),
        (f.symlink_loop(&format!("loop.{ext}")), "cannot read"),
        (format!("{plain}/child.{ext}"), "cannot read"),
        ("/proc/self/mem".to_string(), "cannot read"),
        (
            f.sparse(&format!("huge.{ext}"), (limit + 1).max(200_000_000)),
            "larger than the limit",
        ),
        (
            f.write(&format!("latin1.{ext}"), b"# caf\xe9\n"),
            "not UTF-8",
        ),
    ];
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        use std::os::unix::fs::PermissionsExt;
        let p = f.write(&format!("secret.{ext}"), "x = 1\n");
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o000)).unwrap();
        v.push((p, "Permission denied"));
    }
    v
}

/// Parameter files with bad contents: (file name, text, problem).
#[rustfmt::skip]
const BAD_PARAMS: &[(&str, &str, &str)] = &[
    ("syntax.toml", "[robot\nchassis_mass = 3\n", "line 1"),
    ("section.toml", "[wheels]\nradius = 0.1\n", "unknown field `wheels`"),
    ("dup.toml", "[robot]\nchassis_mass = 1.0\nchassis_mass = 2.0\n", "line 3"),
    ("nanmass.toml", "[robot]\nchassis_mass = nan\n", "robot.chassis_mass = NaN"),
    ("infalpha.toml", "[controller]\nalpha = inf\n", "controller.alpha = inf"),
    ("negalpha.toml", "[controller]\nalpha = -0.5\n", "controller.alpha = -0.5"),
    ("neginf.toml", "[robot]\nwheel_radius = -inf\n", "robot.wheel_radius = -inf"),
    ("neginertia.toml", "[robot]\nwheel_inertia = -0.01\n", "robot.wheel_inertia = -0.01"),
    ("zerotorque.toml", "[robot]\ntorque_max = 0.0\n", "robot.torque_max = 0"),
    ("zerotrack.toml", "[robot]\nhalf_track = 0.0\n", "robot.half_track = 0"),
    ("negwheel.toml", "[robot]\nwheel_mass = -1.0\n", "robot.wheel_mass = -1"),
    ("kdnan.toml", "[controller]\nkd = [15.0, 15.0, nan]\n", "controller.kd[phi] = NaN"),
    ("kplen.toml", "[controller]\nkp = [70.0, 70.0]\n", "invalid length 2"),
    ("kptype.toml", "[controller]\nkp = 70.0\n", "invalid type"),
    ("substeps.toml", "[loop]\nplant_substeps = -1\n", "invalid value"),
    ("substepsbig.toml", "[loop]\nplant_substeps = 100000\n", "loop.plant_substeps = 100000"),
    ("dtbig.toml", "[loop]\ndt = 1e9\n", "loop.dt = 1.000e9"),
    ("dtnan.toml", "[loop]\ndt = nan\n", "loop.dt = NaN"),
    ("counts.toml", "[sensor]\nencoder_counts_per_rev = 1.5\n", "invalid type"),
    ("noise.toml", "[sensor]\nnoise_position = -1.0\n", "sensor.noise_position = -1"),
    ("delay.toml", "[sensor]\none_sample_delay = \"yes\"\n", "invalid type"),
    ("gust.toml", "[[disturbance]]\nkind = \"gust\"\n", "unknown variant `gust`"),
    ("pulse.toml", "[[disturbance]]\nkind = \"pulse\"\nstart = 2.0\nend = 1.0\ntorque = [1.0, 1.0]\n", "disturbance[0].end = 1"),
    ("omega.toml", "[[disturbance]]\nkind = \"harmonic\"\namplitude = [1.0, 1.0]\nomega = nan\n", "disturbance[0].omega = NaN"),
    ("steptorque.toml", "[[disturbance]]\nkind = \"step\"\nonset = 1.0\n", "missing field `torque`"),
    // toml echoes the key; its carriage return must not break the line.
    ("crkey.toml", "[robot]\n\"mass\\r\" = 3.0\n", "unknown field `mass\\r`"),
];

/// Trajectory CSVs with bad contents: (file name, text after the header, problem).
#[rustfmt::skip]
const BAD_CSVS: &[(&str, &str, &str)] = &[
    ("overflow.csv", "0,0,0,0,0,0,0,0,0,0\n0.1,1e400,0,0,0,0,0,0,0,0\n", "line 3: column 'x' is not finite"),
    ("neginf.csv", "0,0,0,0,0,0,0,0,0,0\n0.1,0,0,0,0,0,0,0,-inf,0\n", "line 3: column 'y_ddot' is not finite"),
    ("inf-t.csv", "0,0,0,0,0,0,0,0,0,0\ninf,0,0,0,0,0,0,0,0,0\n", "line 3: column 't' is not finite"),
    ("neg-t.csv", "-1,0,0,0,0,0,0,0,0,0\n", "line 2: t must start at 0"),
    ("blank.csv", "\n\n", "no samples after the header"),
    ("short.csv", "0,0,0\n", "line 2: expected 10 columns, found 3"),
    ("hex.csv", "0,0,0,0,0,0,0,0,0,0x1F\n", "line 2: column 'phi_ddot' is not a number"),
    // The field is echoed; its carriage return must not break the line.
    ("cr.csv", "0,1\r2,0,0,0,0,0,0,0,0\n", "line 2: column 'x' is not a number: '1\\r2'"),
];

/// A layout that plans in a fraction of a second.
const MINIMAL: &str = "[floor]\nwidth = 10.0\nheight = 8.0\n[start]\nx = 2.0\ny = 2.0\nphi = 0.0\n\
    [goal]\nx = 8.0\ny = 6.0\nphi = 1.0\n";
const GOAL: &str = "[goal]\nx = 8.0\ny = 6.0\nphi = 1.0\n";

/// Layouts with bad contents: (file name, text, replace, by, problem). In the text
/// `{M}` stands for [`MINIMAL`] and `{N}` for it without its goal; then the first
/// `replace` (if not empty) is replaced by `by`.
#[rustfmt::skip]
const BAD_LAYOUTS: &[(&str, &str, &str, &str, &str)] = &[
    ("wnan.toml", "{M}", "width = 10.0", "width = nan", "floor.width: NaN is not finite"),
    ("hinf.toml", "{M}", "height = 8.0", "height = inf", "floor.height: inf is not finite"),
    ("wneg.toml", "{M}", "width = 10.0", "width = -10.0", "floor.width: -10 must be > 0"),
    ("wzero.toml", "{M}", "width = 10.0", "width = 0.0", "floor.width: 0 must be > 0"),
    ("wtype.toml", "{M}", "width = 10.0", "width = \"wide\"", "invalid type"),
    ("startinf.toml", "{M}", "x = 2.0", "x = inf", "start.x: inf is not finite"),
    ("startout.toml", "{M}", "x = 2.0", "x = -1.0", "start: (-1, 2) is outside the floor"),
    ("goalnan.toml", "{M}", "phi = 1.0", "phi = nan", "goal.phi: NaN is not finite"),
    // Huge values are printed readably, in one short line.
    ("goalhuge.toml", "{M}", "x = 8.0", "x = 1e308", "goal: (1.000e308, 6) is outside the floor 10 x 8"),
    ("goalneghuge.toml", "{M}", "x = 8.0", "x = -1e300", "goal: (-1.000e300, 6) is outside the floor"),
    ("nostart.toml", "{M}", "[start]\nx = 2.0\ny = 2.0\nphi = 0.0\n", "", "missing field `start`"),
    ("nofloor.toml", "{M}", "[floor]\nwidth = 10.0\nheight = 8.0\n", "", "missing field `floor`"),
    ("blank.toml", "", "", "", "missing field `floor`"),
    ("robot.toml", "{M}[robot]\nwheel_radius = 0.1\n", "", "", "unknown field `robot`"),
    ("syntax.toml", "{M}[[obstacle]\n", "", "", "layout line 12"),
    ("circle.toml", "{M}[[obstacle]]\nkind = \"circle\"\nr = 1.0\n", "", "", "unknown variant `circle`"),
    ("rectneg.toml", "{M}[[obstacle]]\nkind = \"rect\"\nx = 1.0\ny = 1.0\nwidth = 1.0\nheight = -1.0\n", "", "", "obstacle[0].height: -1 must be > 0"),
    ("rectnan.toml", "{M}[[obstacle]]\nkind = \"rect\"\nx = 1.0\ny = 1.0\nwidth = 1.0\nheight = 1.0\nangle = nan\n", "", "", "obstacle[0].angle: NaN is not finite"),
    ("polyinf.toml", "{M}[[obstacle]]\nkind = \"polygon\"\npoints = [[1.0, 1.0], [2.0, 1.0], [inf, 2.0]]\n", "", "", "obstacle[0].points: inf is not finite"),
    ("vmax.toml", "{M}[planner]\nv_max = 0.0\n", "", "", "planner.v_max: 0 must be > 0"),
    ("amax.toml", "{M}[planner]\na_max = nan\n", "", "", "planner.a_max: NaN is not finite"),
    ("wheel.toml", "{M}[planner]\nwheel_speed_max = -inf\n", "", "", "planner.wheel_speed_max: -inf is not finite"),
    ("clear.toml", "{M}[planner]\nclearance = -1.0\n", "", "", "planner.clearance: must be >= 0"),
    ("fine.toml", "{M}[planner]\nresolution = 1e-6\n", "", "", "grid cells (at most 2e7)"),
    ("speed.toml", "{M}[planner]\nspeed = 1.0\n", "", "", "unknown field `speed`"),
    ("both.toml", "visit = [\"a\"]\n{M}", "", "", "give either [goal] or visit, not both"),
    ("empty.toml", "visit = []\n{N}", "", "", "visit: is empty"),
    ("nogoal.toml", "{N}", "", "", "goal: missing"),
    // Station names are echoed; a line break in one must not break the line.
    ("newline.toml", "visit = [\"dock\\nbay\"]\n{N}", "", "", "visit: unknown station 'dock\\nbay'"),
    ("dupname.toml", "visit = [\"a\\r\"]\n{N}[[station]]\nname = \"a\\r\"\nx = 1.0\ny = 1.0\nphi = 0.0\n[[station]]\nname = \"a\\r\"\nx = 3.0\ny = 1.0\nphi = 0.0\n", "", "", "station[1]: duplicate name 'a\\r'"),
];

fn layout_text(template: &str, replace: &str, by: &str) -> String {
    let text = template
        .replace("{M}", MINIMAL)
        .replace("{N}", &MINIMAL.replace(GOAL, ""));
    if replace.is_empty() {
        text
    } else {
        text.replacen(replace, by, 1)
    }
}

/// Deeply nested TOML: toml's recursion limit must refuse it (not the stack).
fn deep_toml() -> String {
    format!("x = {}", "[".repeat(100_000))
}

// ---------------------------------------------------------------------------------
// wmr sim and wmr table
// ---------------------------------------------------------------------------------

#[test]
fn sim_and_table_refuse_hostile_files_and_flags_with_one_line_and_exit_code_2() {
    let f = Files::new("hostile-sim");
    let out = f.out("run");
    let o = out.display().to_string();
    let mut rows = Vec::new();
    let mut add = |cmd: &str, extra: &[&str], source: &str, problem: &str| {
        let mut args = vec![cmd, "--out", &o];
        if !extra.contains(&"--duration") && !extra.contains(&"--trajectory") {
            args.extend(["--duration", "1"]);
        }
        args.extend_from_slice(extra);
        rows.push(row("wmr", &args, source, problem, &out));
    };

    for (p, problem) in unreadable(&f, "toml", MAX_PARAMS_BYTES) {
        add("sim", &["--params", &p], &format!("--params {p}"), problem);
        add(
            "table",
            &["--params", &p],
            &format!("--params {p}"),
            problem,
        );
    }
    for (name, text, problem) in BAD_PARAMS {
        let p = f.write(name, text);
        add("sim", &["--params", &p], &format!("--params {p}"), problem);
    }
    let p = f.write("deep.toml", deep_toml());
    add(
        "sim",
        &["--params", &p],
        &format!("--params {p}"),
        "max recursion depth",
    );
    let p = f.write("table-alpha.toml", "[controller]\nalpha = nan\n");
    add(
        "table",
        &["--params", &p],
        &format!("--params {p}"),
        "controller.alpha = NaN",
    );

    for (p, problem) in unreadable(&f, "csv", MAX_TRAJECTORY_BYTES) {
        add(
            "sim",
            &["--trajectory", &p],
            &format!("--trajectory {p}"),
            problem,
        );
        add(
            "table",
            &["--trajectory", &p],
            &format!("--trajectory {p}"),
            problem,
        );
    }
    for (name, body, problem) in BAD_CSVS {
        let p = f.write(name, format!("{CSV_HEADER}\n{body}"));
        add(
            "sim",
            &["--trajectory", &p, "--duration", "1"],
            &format!("--trajectory {p}"),
            problem,
        );
    }
    let p = f.write(
        "bom.csv",
        format!("\u{feff}{CSV_HEADER}\n0,0,0,0,0,0,0,0,0,0\n"),
    );
    add(
        "sim",
        &["--trajectory", &p],
        &format!("--trajectory {p}"),
        "line 1: header",
    );
    // An absurd duration from the file: its last t is the default run length.
    let long = f.write(
        "long.csv",
        format!("{CSV_HEADER}\n0,0,0,0,0,0,0,0,0,0\n1e12,0,0,0,0,0,0,0,0,0\n"),
    );
    for cmd in ["sim", "table"] {
        add(
            cmd,
            &["--trajectory", &long],
            "--duration 1.000e12",
            "the trajectory's end",
        );
    }
    let absent = f.at("absent-layout.toml");
    let dir = f.mkdir("layout-dir.toml");
    let nan = f.write(
        "nan-layout.toml",
        layout_text("{M}", "width = 10.0", "width = nan"),
    );
    for (p, problem) in [
        (&absent, "cannot read"),
        (&dir, "not a regular file"),
        (&nan, "floor.width: NaN"),
    ] {
        let t = format!("layout:{p}");
        add(
            "sim",
            &["--trajectory", &t, "--duration", "1"],
            &format!("--trajectory {t}"),
            problem,
        );
        add(
            "table",
            &["--trajectory", &t, "--duration", "1"],
            &format!("--trajectory {t}"),
            problem,
        );
    }

    #[rustfmt::skip]
    let flags: &[(&str, &[&str], &str, &str)] = &[
        ("sim", &["--alpha", "nan"], "--alpha", "controller.alpha = NaN"),
        ("sim", &["--alpha", "inf"], "--alpha", "controller.alpha = inf"),
        ("sim", &["--alpha", "-1"], "--alpha", "controller.alpha = -1"),
        ("table", &["--alpha", "0"], "--alpha", "controller.alpha = 0"),
        ("sim", &["--start-offset", "nan,0,0"], "--start-offset", "'nan' is not a finite number"),
        ("sim", &["--start-offset", "0,inf,0"], "--start-offset", "'inf' is not a finite number"),
        ("sim", &["--start-offset", "1,2,3,4"], "--start-offset", "three comma-separated numbers"),
        ("sim", &["--start-offset", ""], "--start-offset", "three comma-separated numbers"),
        ("sim", &["--duration", "1e12"], "--duration 1.000e12", "out of range"),
        ("sim", &["--duration", "inf"], "--duration inf", "out of range"),
        ("sim", &["--duration", "0"], "--duration 0", "out of range"),
        ("sim", &["--duration", "1e-9"], "--duration 1.000e-9", "out of range"),
        // A negative number with an exponent, which clap would not take as a value.
        ("sim", &["--duration", "-1e-9"], "--duration -1.000e-9", "out of range"),
        ("table", &["--alpha", "-1e-3"], "--alpha", "controller.alpha = -0.001"),
        ("table", &["--duration", "1e12"], "--duration 1.000e12", "out of range"),
        ("table", &["--duration", "-1"], "--duration -1", "out of range"),
        ("table", &["--duration", "nan"], "--duration NaN", "out of range"),
        ("sim", &["--style", "wavy"], "--style", "invalid value 'wavy'"),
        ("sim", &["--trajectory", ""], "--trajectory", "cannot read"),
        ("sim", &["--params", ""], "--params", "a value is required"),
        ("table", &["--controller", "rmac-pd"], "--controller", "unexpected argument"),
    ];
    for (cmd, args, source, problem) in flags {
        add(cmd, args, source, problem);
    }
    // --out naming a regular file: refused, and the file left as it was.
    let file_out = f.write("out-is-a-file", "keep\n");
    rows.push(row(
        "wmr",
        &["sim", "--duration", "1", "--out", &file_out],
        &format!("--out {file_out}"),
        "cannot create",
        &out,
    ));
    run_table("sim-table", rows, &f.dir.0);
    assert_eq!(std::fs::read_to_string(&file_out).unwrap(), "keep\n");
}

// ---------------------------------------------------------------------------------
// wmr plan: layouts and map_server maps
// ---------------------------------------------------------------------------------

/// A map_server YAML naming `image`: 0.25 m pixels.
fn yaml(image: &str) -> String {
    format!(
        "image: {image}\nresolution: 0.25\norigin: [0.0, 0.0, 0.0]\n\
         occupied_thresh: 0.65\nfree_thresh: 0.196\nnegate: 0\n"
    )
}

/// A map request for the map `yaml`, start and goal on a 10 m x 8 m map.
fn request(yaml: &str) -> String {
    format!("map = \"{yaml}\"\n[start]\nx = 2.0\ny = 2.0\nphi = 0.0\n{GOAL}")
}

/// Map YAML files with bad contents, each named by a request of its own:
/// (file name, text, problem after the file's name).
#[rustfmt::skip]
const BAD_YAMLS: &[(&str, &str, &str)] = &[
    ("nores.yaml", "image: map.pgm\norigin: [0.0, 0.0, 0.0]\noccupied_thresh: 0.65\nfree_thresh: 0.196\nnegate: 0\n", "map yaml: missing key 'resolution'"),
    ("noimage.yaml", "resolution: 0.25\norigin: [0.0, 0.0, 0.0]\noccupied_thresh: 0.65\nfree_thresh: 0.196\nnegate: 0\n", "map yaml: missing key 'image'"),
    ("empty.yaml", "", "map yaml: missing key 'image'"),
    ("unknown.yaml", "image: map.pgm\nspeed: 3\n", "map yaml line 2: unknown key 'speed'"),
    ("resnan.yaml", "image: map.pgm\nresolution: nan\n", "map yaml line 2: resolution: NaN is not finite"),
    ("resneg.yaml", "image: map.pgm\nresolution: -0.25\n", "map yaml line 2: resolution: -0.25 must be > 0"),
    ("restype.yaml", "resolution: [0.25]\n", "map yaml line 1: resolution: expected a number, found '[0.25]'"),
    ("originf.yaml", "origin: [inf, 0.0, 0.0]\n", "map yaml line 1: origin: inf is not finite"),
    ("yaw.yaml", "image: map.pgm\nresolution: 0.25\norigin: [0.0, 0.0, 0.5]\noccupied_thresh: 0.65\nfree_thresh: 0.196\nnegate: 0\n", "map yaml line 3: origin: yaw 0.5 is not supported"),
    ("thresh.yaml", "image: map.pgm\nresolution: 0.25\norigin: [0.0, 0.0, 0.0]\noccupied_thresh: 0.65\nfree_thresh: 0.9\nnegate: 0\n", "map yaml line 5: free_thresh: 0.9 must be < occupied_thresh"),
    ("occ.yaml", "occupied_thresh: 1.5\n", "map yaml line 1: occupied_thresh: 1.5 is outside [0, 1]"),
    ("repeat.yaml", "negate: 0\nnegate: 1\n", "map yaml line 2: negate: repeated"),
    ("raw.yaml", "mode: raw\n", "map yaml line 1: mode: raw is not supported"),
    ("flow.yaml", "{image: map.pgm, speed: 3}\n", "map yaml line 1: unknown key 'speed'"),
    // A carriage return in a value (a YAML escape) is echoed escaped: the message stays one line.
    ("cr.yaml", "negate: \"0\\r1\"\n", "map yaml line 1: negate: expected 0 or 1, found '0\\r1'"),
    // A lone carriage return is a YAML line break.
    ("lonecr.yaml", "negate: 0\r1\n", "map yaml line 2: simple key expected ':'"),
];

/// Map images with bad contents, each named by a YAML and a request of their own:
/// (file name, bytes, problem after the file's name).
#[rustfmt::skip]
const BAD_IMAGES: &[(&str, &[u8], &str)] = &[
    ("short.pgm", b"P5\n40 32\n255\n\xfe\xfe\xfe", "map image: PGM: truncated, expected 1280 pixel bytes, found 3"),
    ("wide.pgm", b"P5\n100000 100000\n255\n", "map image: 100000 x 100000 pixels is too large"),
    ("zero.pgm", b"P5\n0 32\n255\n", "map image: empty image 0 x 32"),
    ("maxval.pgm", b"P2\n2 1\n0\n0 0\n", "map image: PGM: Image MAXVAL is zero"),
    ("maxval16.pgm", b"P5\n2 1\n65535\n\0\0\0\0", "map image: PGM: maxval 65535 is not supported"),
    ("ascii.pgm", b"P2\n2 1\n255\n0 x\n", "map image: PGM: Error parsing \"x\" as sample"),
    ("above.pgm", b"P2\n2 1\n15\n0 16\n", "map image: PGM: pixel value 16 above maxval 15"),
    ("header.pgm", b"P5\n# only a comment", "map image: PGM: the header ends before its width"),
    ("garbage.png", b"\x89PNG\r\n\x1a\nZZZZZZZZZZZZZZZZZZZZZZZZZZZZZZZZ", "map image: PNG:"),
    ("gif.pgm", b"GIF89a\x01\x00\x01\x00", "map image: not a PGM (P5/P2) or PNG image"),
    ("empty.pgm", b"", "map image: not a PGM (P5/P2) or PNG image"),
];

/// A 40 x 32 free map (10 m x 8 m at 0.25 m) as binary PGM.
fn free_pgm() -> Vec<u8> {
    [b"P5\n40 32\n255\n".as_slice(), &[254u8; 40 * 32]].concat()
}

fn encode_png(width: u32, height: u32, pixels: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    let mut enc = png::Encoder::new(&mut out, width, height);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(png::BitDepth::Eight);
    enc.write_header()
        .unwrap()
        .write_image_data(pixels)
        .unwrap();
    out
}

#[test]
fn plan_refuses_hostile_layouts_maps_and_flags_with_one_line_and_exit_code_2() {
    let f = Files::new("hostile-plan");
    let outdir = f.out("planned");
    let csv = outdir.join("traj.csv").display().to_string();
    let png = outdir.join("plan.png").display().to_string();
    let good = layouts().join("factory.toml").display().to_string();
    let mut rows = Vec::new();
    let mut add = |layout: &str, extra: &[&str], source: &str, problem: &str| {
        let mut args = vec!["plan", "--layout", layout, "--out", &csv, "--plot", &png];
        args.extend_from_slice(extra);
        rows.push(row("wmr", &args, source, problem, &outdir));
    };

    for (p, problem) in unreadable(&f, "toml", MAX_PARAMS_BYTES) {
        add(&p, &[], &format!("--layout {p}"), problem);
        add(&good, &["--params", &p], &format!("--params {p}"), problem);
    }
    for (name, template, replace, by, problem) in BAD_LAYOUTS {
        let p = f.write(name, layout_text(template, replace, by));
        add(&p, &[], &format!("--layout {p}"), problem);
    }
    let p = f.write("deep.toml", deep_toml());
    add(&p, &[], &format!("--layout {p}"), "max recursion depth");
    for (name, text, problem) in &BAD_PARAMS[..6] {
        let p = f.write(&format!("params-{name}"), text);
        add(&good, &["--params", &p], &format!("--params {p}"), problem);
    }
    add(
        &good,
        &["--style", "wavy"],
        "--style",
        "invalid value 'wavy'",
    );
    add(
        &good,
        &["--layout", &good],
        "--layout",
        "cannot be used multiple times",
    );

    // Map requests: the request, its YAML and its image broken in turn. The message
    // names the request, and the file in it at fault as the request names it.
    let pgm = free_pgm();
    f.write("map.pgm", &pgm);
    f.write("good.yaml", yaml("map.pgm"));
    let mut maps: Vec<(String, String)> = Vec::new();
    for (name, text, problem) in BAD_YAMLS {
        f.write(name, text);
        maps.push((
            f.write(&format!("{name}.job.toml"), request(name)),
            format!("{name}: {problem}"),
        ));
    }
    let png_bytes = encode_png(40, 32, &[254; 40 * 32]);
    let cut_png = png_bytes[..png_bytes.len() - 20].to_vec();
    let mut images: Vec<(&str, &[u8], &str)> = BAD_IMAGES.to_vec();
    images.push((
        "half.pgm",
        &pgm[..pgm.len() / 2],
        "map image: PGM: truncated, expected 1280",
    ));
    images.push(("cut.png", &cut_png, "map image: PNG:"));
    for (name, bytes, problem) in images {
        f.write(name, bytes);
        let y = format!("{name}.yaml");
        f.write(&y, yaml(name));
        maps.push((
            f.write(&format!("{y}.job.toml"), request(&y)),
            format!("{name}: {problem}"),
        ));
    }
    f.sparse("huge.pgm", MAX_MAP_BYTES + 1);
    f.write("huge-pgm.yaml", yaml("huge.pgm"));
    f.sparse("huge-meta.yaml", MAX_MAP_BYTES + 1);
    f.mkdir("dir.pgm");
    f.write("dir-pgm.yaml", yaml("dir.pgm"));
    f.mkdir("dir.yaml");
    f.write("gone-pgm.yaml", yaml("gone.pgm"));
    f.write("latin1.yaml", b"image: caf\xe9.pgm\n");
    #[rustfmt::skip]
    let requests: &[(&str, String, &str)] = &[
        ("absent.job.toml", request("absent.yaml"), "cannot load 'absent.yaml': cannot read"),
        ("dir.job.toml", request("dir.yaml"), "cannot load 'dir.yaml': not a regular file"),
        ("huge-meta.job.toml", request("huge-meta.yaml"), "cannot load 'huge-meta.yaml': file is"),
        ("latin1.job.toml", request("latin1.yaml"), "cannot load 'latin1.yaml': not UTF-8"),
        ("huge-pgm.job.toml", request("huge-pgm.yaml"), "cannot load 'huge.pgm': file is"),
        ("dir-pgm.job.toml", request("dir-pgm.yaml"), "cannot load 'dir.pgm': not a regular file"),
        ("gone-pgm.job.toml", request("gone-pgm.yaml"), "cannot load 'gone.pgm': cannot read"),
        // The request's map path is echoed; a line break in it must not break the line.
        ("newline.job.toml", request("bad\\nname.yaml"), "cannot load 'bad\\nname.yaml'"),
        ("floor.job.toml", format!("{}[floor]\nwidth = 1.0\n", request("good.yaml")), "unknown field `floor`"),
        ("maptype.job.toml", "map = 5\n".into(), "invalid type"),
        ("nostart.job.toml", format!("map = \"good.yaml\"\n{GOAL}"), "missing field `start`"),
        ("outside.job.toml", request("good.yaml").replace("x = 8.0", "x = 80.0"), "goal: (80, 6) is outside the floor"),
        ("startnan.job.toml", request("good.yaml").replace("x = 2.0", "x = nan"), "start.x: NaN is not finite"),
        ("visit.job.toml", format!("visit = [\"dock\\u001b[2J\"]\n{}", request("good.yaml").replace(GOAL, "")), "unknown station 'dock\\u{1b}[2J'"),
    ];
    for (name, text, problem) in requests {
        maps.push((f.write(name, text), problem.to_string()));
    }
    for (p, problem) in &maps {
        add(p, &[], &format!("--layout {p}"), problem);
    }
    // Limits that crawl: the plan would last for ages (its sample count overflows), so
    // it is refused before it is sampled.
    let slow = f.write("slow.toml", format!("{MINIMAL}[planner]\nv_max = 1e-300\n"));
    add(
        &slow,
        &[],
        &format!("--layout {slow}"),
        "longer than a trajectory holds",
    );
    let spin = f.write(
        "spin.toml",
        format!("{MINIMAL}[planner]\nwheel_speed_max = 1e-300\n"),
    );
    add(
        &spin,
        &[],
        &format!("--layout {spin}"),
        "longer than a trajectory holds",
    );
    let tiny = f.write("tiny-wheel.toml", "[robot]\nwheel_radius = 1e-300\n");
    add(
        &good,
        &["--params", &tiny],
        &format!("--layout {good}"),
        "longer than a trajectory holds",
    );

    // Outputs that cannot be written leave nothing behind: not the CSV when the picture
    // cannot be drawn, not the picture when the CSV cannot be written, and no temporary
    // file beside an --out or a --plot that is a directory.
    let nowhere = f.at("no-such-dir/plan.png");
    let args = ["plan", "--layout", &good, "--out", &csv, "--plot", &nowhere];
    rows.push(row(
        "wmr",
        &args,
        &format!("--plot {nowhere}"),
        "no directory",
        &outdir,
    ));
    // Each in a directory of its own: the rows run two at a time, and a temporary file
    // one of them writes (and removes) must not show up in another's directory.
    let holder = f.out("holder-out");
    let dir_out = f.mkdir("holder-out/traj.csv");
    let args = ["plan", "--layout", &good, "--out", &dir_out];
    rows.push(row(
        "wmr",
        &args,
        &format!("--out {dir_out}"),
        "is a directory",
        &holder,
    ));
    let holder = f.out("holder-plot");
    let dir_plot = f.mkdir("holder-plot/plan.png");
    let beside = holder.join("new.csv").display().to_string();
    let args = [
        "plan", "--layout", &good, "--out", &beside, "--plot", &dir_plot,
    ];
    rows.push(row(
        "wmr",
        &args,
        &format!("--plot {dir_plot}"),
        "is a directory",
        &holder,
    ));
    let holder = PathBuf::from(f.mkdir("holder-drawn"));
    let file = f.write("a-file", "x\n");
    let blocked = format!("{file}/sub/traj.csv");
    let drawn = holder.join("drawn.png").display().to_string();
    let args = [
        "plan", "--layout", &good, "--out", &blocked, "--plot", &drawn,
    ];
    rows.push(row(
        "wmr",
        &args,
        &format!("--out {file}/sub"),
        "cannot create",
        &holder,
    ));
    run_table("plan", rows, &f.dir.0);
}

// ---------------------------------------------------------------------------------
// wmr run --config
// ---------------------------------------------------------------------------------

/// Stack configs with bad contents: (file name, text, problem). `{S}` stands for a
/// `[scenario]` that names figure8, so that no row would plan a layout.
#[rustfmt::skip]
const BAD_CONFIGS: &[(&str, &str, &str)] = &[
    ("unknown.toml", "{S}[timing]\nbogus = 1\n", "line 4: unknown field `bogus`"),
    ("section.toml", "{S}[robot]\nmass = 1\n", "unknown field `robot`"),
    ("syntax.toml", "[timing\n", "line 1"),
    ("type.toml", "{S}[timing]\nconnect_timeout_s = \"soon\"\n", "invalid type"),
    ("nan.toml", "{S}[timing]\nbrake_decel = nan\n", "timing.brake_decel NaN: must be finite and > 0"),
    ("inf.toml", "{S}[timing]\nconnect_timeout_s = inf\n", "timing.connect_timeout_s inf: out of range"),
    ("zero.toml", "{S}[timing]\nbrake_timeout_s = 0.0\n", "timing.brake_timeout_s 0: out of range"),
    ("neg.toml", "{S}[timing]\nuntil_stopped_plan_s = -1.0\n", "timing.until_stopped_plan_s -1: out of range"),
    // Waits that would overflow their deadline or never end.
    ("wait1e300.toml", "{S}[timing]\nconnect_timeout_s = 1e300\n", "timing.connect_timeout_s 1.000e300: out of range"),
    ("hour.toml", "{S}[timing]\nbrake_timeout_s = 3601.0\n", "timing.brake_timeout_s 3601: out of range"),
    ("waitnan.toml", "{S}[timing]\nconnect_timeout_s = nan\n", "timing.connect_timeout_s NaN: out of range"),
    ("waitneg.toml", "{S}[timing]\nconnect_timeout_s = -1.0\n", "timing.connect_timeout_s -1: out of range"),
    ("planinf.toml", "{S}[timing]\nuntil_stopped_plan_s = inf\n", "timing.until_stopped_plan_s inf: out of range"),
    ("lead.toml", "{S}[timing]\nplant_lead_us = 1000\n", "timing.plant_lead_us 1000: must be at most 500"),
    ("leadneg.toml", "{S}[timing]\nplant_lead_us = -1\n", "invalid value"),
    ("grace.toml", "{S}[timing]\nstop_grace_ms = 1.5\n", "invalid type"),
    ("prio0.toml", "{S}[process.sensor]\nrt_priority = 0\n", "process.sensor.rt_priority must be 1-99"),
    ("prio100.toml", "{S}[process.plant]\nrt_priority = 100\n", "process.plant.rt_priority must be 1-99"),
    ("prio300.toml", "{S}[process.controller]\nrt_priority = 300\n", "invalid value"),
    ("cpu.toml", "{S}[process.planner]\ncpu = -1\n", "invalid value"),
    // CPU_SET would write past the CPU set.
    ("cpubig.toml", "{S}[process.planner]\ncpu = 5000\n", "process.planner.cpu 5000: must be 0-1023"),
    ("cpuset.toml", "{S}[process.sensor]\ncpu = 1024\n", "process.sensor.cpu 1024: must be 0-1023"),
    ("proc.toml", "{S}[process.driver]\ncpu = 1\n", "unknown field `driver`"),
    ("mode.toml", "{S}[stack]\nmode = \"turbo\"\n", "unknown variant `turbo`"),
    ("outtype.toml", "{S}[stack]\nout = 5\n", "invalid type"),
    ("law.toml", "[scenario]\ncontroller = \"pid\"\n", "unknown variant `pid`"),
    ("style.toml", "[scenario]\nstyle = \"wavy\"\n", "unknown variant `wavy`"),
    ("trackerr.toml", "{S}[safety]\nmax_tracking_error = [0.3, 0.0]\n", "safety.max_tracking_error [0.3, 0.0]: must be two finite numbers > 0 (m, rad)"),
    ("trackerrnan.toml", "{S}[safety]\nmax_tracking_error = [nan, 0.5]\n", "safety.max_tracking_error [NaN, 0.5]: must be two finite numbers > 0"),
    ("trackerrneg.toml", "{S}[safety]\nmax_tracking_error = [0.3, -inf]\n", "safety.max_tracking_error [0.3, -inf]: must be two finite numbers > 0"),
    ("trackerrlen.toml", "{S}[safety]\nmax_tracking_error = [0.3]\n", "invalid length 1"),
    ("offset.toml", "{S}start_offset = [0.0, 0.0]\n", "invalid length 2"),
    ("offsetnan.toml", "{S}start_offset = [nan, 0.0, 0.0]\n", "scenario.start_offset [NaN, 0.0, 0.0]: must be three finite numbers"),
    // Checked even when --stack overrides it.
    ("id.toml", "{S}[stack]\nid = \"a/b\"\n", "stack.id \"a/b\": must be 1-32 characters"),
    ("stopped.toml", "{S}until_stopped = \"yes\"\n", "invalid type"),
    ("crkey.toml", "{S}\"x\\r\" = 1\n", "unknown field `x\\r`"),
    // A process of the loop is never restarted mid-run: its crash is a stop.
    ("supsensor.toml", "{S}[supervise]\nsensor = \"restart\"\n", "supervise.sensor = \"restart\": sensor-proc is in the 1 kHz loop, whose crash stops the robot; it is never restarted mid-run (only \"stop\")"),
    ("supcontroller.toml", "{S}[supervise]\ncontroller = \"restart\"\n", "supervise.controller = \"restart\": controller-proc is in the 1 kHz loop"),
    ("supplant.toml", "{S}[supervise]\nplant = \"ignore\"\n", "supervise.plant = \"ignore\": plant-proc is in the 1 kHz loop"),
    ("suppolicy.toml", "{S}[supervise]\nplanner = \"always\"\n", "unknown variant `always`"),
    ("supkey.toml", "{S}[supervise]\nretries = 3\n", "unknown field `retries`"),
    ("supwindow.toml", "{S}[supervise]\nwindow_s = 0.0\n", "supervise.window_s 0: out of range"),
    ("supwinnan.toml", "{S}[supervise]\nwindow_s = nan\n", "supervise.window_s NaN: out of range"),
    ("supmax.toml", "{S}[supervise]\nmax_restarts = 1000\n", "supervise.max_restarts 1000: out of range"),
    ("supbackoff.toml", "{S}[supervise]\nbackoff_s = 10.0\nbackoff_max_s = 1.0\n", "supervise.backoff_max_s 1: below backoff_s 10"),
    ("supbackinf.toml", "{S}[supervise]\nbackoff_max_s = 1e300\n", "supervise.backoff_max_s 1.000e300: out of range"),
];

/// Stack configs that parse but whose merged scenario is refused: (file name, text,
/// source, problem); the message names the config and the setting's key in it, and a
/// file named in the config by its path (`DIR` is the config's directory).
#[rustfmt::skip]
const BAD_SCENARIOS: &[(&str, &str, &str, &str)] = &[
    ("duration.toml", "{S}duration = 1e12\n", "--config DIR/duration.toml: scenario.duration 1.000e12", "out of range"),
    ("durnan.toml", "{S}duration = nan\n", "--config DIR/durnan.toml: scenario.duration NaN", "out of range"),
    ("alpha.toml", "{S}alpha = 5.0\n", "--config DIR/alpha.toml: scenario.alpha", "controller.alpha = 5"),
    ("params.toml", "{S}params = \"absent-params.toml\"\n", "--config DIR/params.toml: scenario.params DIR/absent-params.toml", "cannot read"),
    ("badparams.toml", "{S}params = \"nanmass.toml\"\n", "--config DIR/badparams.toml: scenario.params DIR/nanmass.toml", "robot.chassis_mass = NaN"),
    ("traj.toml", "[scenario]\ntrajectory = \"absent.csv\"\n", "--config DIR/traj.toml: scenario.trajectory DIR/absent.csv", "cannot read"),
    ("layout.toml", "[scenario]\ntrajectory = \"layout:absent-layout.toml\"\n", "--config DIR/layout.toml: scenario.trajectory layout:DIR/absent-layout.toml", "cannot read"),
    ("lockstop.toml", "{S}until_stopped = true\n[stack]\nmode = \"lockstep\"\n", "--config DIR/lockstop.toml: scenario.until_stopped", "only in realtime mode"),
    // Longer than the planner's one trajectory holds (1200 s at 1 kHz).
    ("planlong.toml", "{S}until_stopped = true\n[timing]\nuntil_stopped_plan_s = 1e12\n", "--config DIR/planlong.toml: timing.until_stopped_plan_s 1.000e12", "out of range"),
    ("durlong.toml", "{S}duration = 2000.0\n", "--config DIR/durlong.toml: scenario.duration 2000", "out of range for a stack"),
];

fn config_text(template: &str) -> String {
    template.replace("{S}", "[scenario]\ntrajectory = \"figure8\"\n")
}

#[test]
fn run_refuses_hostile_stack_configs_and_flags_before_starting_any_process() {
    let f = Files::new("hostile-run");
    // The launcher creates the output directory just before it spawns the processes,
    // so an absent directory also shows that none was started.
    let out = f.out("run");
    let o = out.display().to_string();
    // Its own stack id, so that a row that got past validation by mistake could never
    // join someone else's stack.
    let stack = stack_id("hostile");
    let mut rows = Vec::new();
    let mut add = |extra: &[&str], source: &str, problem: &str| {
        let mut args = vec!["run", "--quiet", "--out", &o];
        if !extra.contains(&"--stack") {
            args.extend(["--stack", &stack]);
        }
        if !extra.contains(&"--config") && !extra.contains(&"--trajectory") {
            args.extend(["--trajectory", "figure8"]);
        }
        args.extend_from_slice(extra);
        rows.push(row("wmr", &args, source, problem, &out));
    };

    for (p, problem) in unreadable(&f, "toml", MAX_PARAMS_BYTES) {
        add(&["--config", &p], &format!("--config {p}"), problem);
    }
    for (name, template, problem) in BAD_CONFIGS {
        let p = f.write(name, config_text(template));
        add(&["--config", &p], &format!("--config {p}"), problem);
    }
    let p = f.write("deep.toml", deep_toml());
    add(
        &["--config", &p],
        &format!("--config {p}"),
        "max recursion depth",
    );
    f.write("nanmass.toml", "[robot]\nchassis_mass = nan\n");
    let dir = f.dir.0.display().to_string();
    for (name, template, source, problem) in BAD_SCENARIOS {
        let p = f.write(name, config_text(template));
        add(&["--config", &p], &source.replace("DIR", &dir), problem);
    }
    let nan_params = f.write("nan-params.toml", "[robot]\nchassis_mass = nan\n");
    let csv_dir = f.mkdir("a-directory.csv");
    let long_id = "x".repeat(33);
    #[rustfmt::skip]
    let flags: &[(&[&str], &str, &str)] = &[
        (&["--stack", "bad id!"], "--stack bad id!", "must be 1-32 characters"),
        (&["--stack", "a/../b"], "--stack a/../b", "must be 1-32 characters"),
        (&["--stack", ""], "--stack", "must be 1-32 characters"),
        (&["--stack", &long_id], "--stack", "must be 1-32 characters"),
        (&["--duration", "1e12"], "--duration 1.000e12", "out of range"),
        (&["--duration", "-1"], "--duration -1", "out of range"),
        (&["--duration", "nan"], "--duration NaN", "out of range"),
        (&["--duration", "5", "--until-stopped"], "--until-stopped", "cannot be used with"),
        (&["--mode", "lockstep", "--until-stopped"], "--until-stopped", "only in realtime mode"),
        (&["--mode", "turbo"], "--mode", "invalid value 'turbo'"),
        (&["--alpha", "nan"], "--alpha", "controller.alpha = NaN"),
        (&["--start-offset", "0,0,nan"], "--start-offset", "'nan' is not a finite number"),
        (&["--params", &nan_params], &format!("--params {nan_params}"), "robot.chassis_mass = NaN"),
        (&["--trajectory", &csv_dir], &format!("--trajectory {csv_dir}"), "not a regular file"),
    ];
    for (args, source, problem) in flags {
        add(args, source, problem);
    }
    // The config's stack id (without --stack, which would override it), named by its key.
    let p = f.write("stackid.toml", config_text("{S}[stack]\nid = \"a/b\"\n"));
    let args = ["run", "--quiet", "--out", &o, "--config", &p];
    let source = format!("--config {p}: stack.id \"a/b\"");
    rows.push(row("wmr", &args, &source, "must be 1-32 characters", &out));
    run_table("run", rows, &f.dir.0);
}

// ---------------------------------------------------------------------------------
// The process binaries
// ---------------------------------------------------------------------------------

/// Flags every process binary refuses: (args, source, problem).
#[rustfmt::skip]
const BAD_PROC_FLAGS: &[(&[&str], &str, &str)] = &[
    (&["--rt-priority", "0"], "--rt-priority", "0 is not in 1..=99"),
    (&["--rt-priority", "100"], "--rt-priority", "100 is not in 1..=99"),
    (&["--rt-priority", "high"], "--rt-priority", "invalid value 'high'"),
    // A negative number is taken as the flag's value, and refused as out of range.
    (&["--rt-priority", "-1"], "--rt-priority", "-1 is not in 1..=99"),
    (&["--cpu", "-1"], "--cpu", "-1 is not in 0..=1023"),
    // CPU_SET would write past the CPU set.
    (&["--cpu", "5000"], "--cpu", "5000 is not in 0..=1023"),
    (&["--cpu", "1024"], "--cpu", "1024 is not in 0..=1023"),
    (&["--spin-us", "5000"], "--spin-us", "5000 is not in 0..=1000"),
    (&["--spin-us", "-1"], "--spin-us", "invalid value '-1'"),
    (&["--connect-timeout", "soon"], "--connect-timeout", "invalid value 'soon'"),
    // Waits that would overflow their deadline or never end.
    (&["--connect-timeout", "1e300"], "--connect-timeout", "out of range"),
    (&["--connect-timeout", "inf"], "--connect-timeout", "out of range"),
    (&["--connect-timeout", "nan"], "--connect-timeout", "out of range"),
    (&["--connect-timeout", "-1"], "--connect-timeout", "-1 is out of range"),
    (&["--connect-timeout", "-1e-9"], "--connect-timeout", "out of range"),
    (&["--parent-pid", "x"], "--parent-pid", "invalid value 'x'"),
    (&["--params", ""], "--params", "a value is required"),
    // The stack id is checked before anything else, and named by its flag.
    (&["--stack", "bad id!"], "--stack bad id!", "must be 1-32 characters"),
    (&["--stack", "../etc"], "--stack ../etc", "must be 1-32 characters"),
    (&["--stack", ""], "--stack", "must be 1-32 characters"),
    (&["--stack", "sssssssssssssssssssssssssssssssss"], "--stack sss", "must be 1-32 characters"),
    // Echoed escaped: the line break must not break the line.
    (&["--stack", "a\nb"], "--stack a\\nb", "must be 1-32 characters"),
];

/// Flags one process binary refuses: (binary, args, source, problem).
#[rustfmt::skip]
const BAD_OWN_FLAGS: &[(&str, &[&str], &str, &str)] = &[
    ("controller-proc", &["--brake-decel", "nan"], "--brake-decel NaN", "must be a finite value > 0"),
    ("controller-proc", &["--brake-decel", "inf"], "--brake-decel inf", "must be a finite value > 0"),
    ("controller-proc", &["--brake-decel", "0"], "--brake-decel 0", "must be a finite value > 0"),
    ("controller-proc", &["--controller", "pid"], "--controller", "invalid value 'pid'"),
    ("controller-proc", &["--afc", "maybe"], "--afc", "invalid value 'maybe'"),
    ("controller-proc", &["--max-tracking-error", "0.3"], "--max-tracking-error", "two comma-separated numbers"),
    ("controller-proc", &["--max-tracking-error", "0.3,nan"], "--max-tracking-error", "\"nan\" is not a finite number > 0"),
    ("controller-proc", &["--max-tracking-error", "0,0.5"], "--max-tracking-error", "\"0\" is not a finite number > 0"),
    ("plant-proc", &["--lead-us", "600"], "--lead-us", "600 is not in 0..=500"),
    ("plant-proc", &["--start-offset", "nan,0,0"], "--start-offset", "'nan' is not a finite number"),
    ("plant-proc", &["--disturbance", "gust"], "--disturbance", "invalid value 'gust'"),
    // Typed flags: a near miss is refused with the accepted names, never taken as none.
    ("plant-proc", &["--disturbance", "harmonics"], "--disturbance", "invalid value 'harmonics' for '--disturbance <DISTURBANCE>' (expected one of: none, step, harmonic, both)"),
    ("plant-proc", &["--disturbance", "Step"], "--disturbance", "(expected one of: none, step, harmonic, both)"),
    ("plant-proc", &["--firmware", "0.7"], "--firmware", "invalid value '0.7' for '--firmware <FIRMWARE>' (expected one of: 0.5, 0.6)"),
    ("controller-proc", &["--afc", "yes"], "--afc", "(expected one of: on, off)"),
    ("controller-proc", &["--controller", "rmac_pd"], "--controller", "(expected one of: rmac-pd, rmac-pid, kanayama)"),
    ("planner-proc", &["--style", "Smooth"], "--style", "(expected one of: smooth, crisp, arcs)"),
    ("sensor-proc", &["--start-offset", "0,0,inf"], "--start-offset", "'inf' is not a finite number"),
    ("sensor-proc", &["--start-offset", "0,0"], "--start-offset", "three comma-separated numbers"),
    ("planner-proc", &["--duration", "1e12"], "--duration 1.000e12", "out of range"),
    ("planner-proc", &["--duration", "nan"], "--duration NaN", "out of range"),
    ("planner-proc", &["--duration", "inf"], "--duration inf", "out of range"),
    ("planner-proc", &["--duration", "-1"], "--duration -1", "out of range"),
    ("planner-proc", &["--duration", "-1e-9"], "--duration -1.000e-9", "out of range"),
    ("planner-proc", &["--handover-lead", "-1"], "--handover-lead -1", "out of range"),
    ("planner-proc", &["--style", "wavy"], "--style", "invalid value 'wavy'"),
];

#[test]
fn process_binaries_refuse_hostile_files_and_flags_before_joining_a_stack() {
    let f = Files::new("hostile-proc");
    // Its own stack id, so that a row that got past validation by mistake could never
    // join someone else's stack.
    let stack = stack_id("hostile");
    let procs = [
        "planner-proc",
        "controller-proc",
        "plant-proc",
        "sensor-proc",
    ];
    let mut params = unreadable(&f, "toml", MAX_PARAMS_BYTES);
    for (name, text, problem) in [BAD_PARAMS[1], BAD_PARAMS[3], BAD_PARAMS[5], BAD_PARAMS[16]] {
        params.push((f.write(name, text), problem));
    }
    // planner-proc reads the reference too.
    let mut refs: Vec<(String, String)> = unreadable(&f, "csv", MAX_TRAJECTORY_BYTES)
        .into_iter()
        .map(|(p, problem)| (p, problem.to_string()))
        .collect();
    let nan_csv = f.write(
        "nan.csv",
        format!("{CSV_HEADER}\n0,0,0,0,0,0,0,0,0,0\n0.1,0,0,nan,0,0,0,0,0,0\n"),
    );
    refs.push((nan_csv, "line 3: column 'phi' is not finite".into()));
    let layout = f.write(
        "neg.toml",
        layout_text("{M}", "height = 8.0", "height = -8.0"),
    );
    refs.push((
        format!("layout:{layout}"),
        "floor.height: -8 must be > 0".into(),
    ));
    let job = f.write("absent.job.toml", request("absent.yaml"));
    refs.push((
        format!("layout:{job}"),
        "cannot load 'absent.yaml': cannot read".into(),
    ));

    let mut rows = Vec::new();
    for binary in procs {
        let out = f.out(&format!("out-{binary}"));
        let o = out.display().to_string();
        let mut add = |extra: &[&str], source: &str, problem: &str| {
            let mut args = vec!["--out", o.as_str()];
            for (flag, value) in [("--stack", stack.as_str()), ("--connect-timeout", "2")] {
                if !extra.contains(&flag) {
                    args.extend([flag, value]);
                }
            }
            args.extend_from_slice(extra);
            rows.push(row(binary, &args, source, problem, &out));
        };
        for (p, problem) in &params {
            add(&["--params", p], &format!("--params {p}"), problem);
        }
        for (args, source, problem) in BAD_PROC_FLAGS {
            add(args, source, problem);
        }
        for (_, args, source, problem) in BAD_OWN_FLAGS.iter().filter(|r| r.0 == binary) {
            add(args, source, problem);
        }
        if binary == "planner-proc" {
            for (p, problem) in &refs {
                add(&["--trajectory", p], &format!("--trajectory {p}"), problem);
            }
            // The plan a restarted planner resumes from.
            let garbage = f.write("garbage.plan", "not a plan");
            add(
                &["--resume", &garbage],
                &format!("--resume {garbage}"),
                "not a plan file",
            );
            let absent = f.at("absent.plan");
            add(
                &["--resume", &absent],
                &format!("--resume {absent}"),
                "cannot read",
            );
        }
    }
    run_table("processes", rows, &f.dir.0);
}

// ---------------------------------------------------------------------------------
// Fuzzing the parsers through the library
// ---------------------------------------------------------------------------------

/// Cases per fuzz target. With the fixed seed every run tries the same inputs; the
/// corpus is the handful of shipped files (and one written CSV), nothing is stored.
const CASES: u32 = 256;

fn fuzz<S: Strategy>(seed: u64, strategy: S, check: impl Fn(S::Value) -> Result<(), String>)
where
    S::Value: std::fmt::Debug,
{
    let config = Config {
        cases: CASES,
        failure_persistence: None,
        rng_algorithm: RngAlgorithm::ChaCha,
        rng_seed: RngSeed::Fixed(seed),
        max_shrink_iters: 512,
        ..Config::default()
    };
    let mut runner = TestRunner::new(config);
    if let Err(e) = runner.run(&strategy, |v| check(v).map_err(TestCaseError::fail)) {
        panic!("{e}");
    }
}

/// `Ok`, or an error whose message is one non-empty line.
fn one_line<T, E: std::fmt::Display>(what: &str, r: &Result<T, E>) -> Result<(), String> {
    let Err(e) = r else { return Ok(()) };
    let m = e.to_string();
    if m.trim().is_empty() {
        Err(format!("{what}: empty error message"))
    } else if m.contains(['\n', '\r']) {
        Err(format!("{what}: message is not one line: {m:?}"))
    } else {
        Ok(())
    }
}

/// One edit of a seed file; positions wrap around its length.
#[derive(Debug, Clone)]
enum Edit {
    Flip(usize, u8),
    Insert(usize, Vec<u8>),
    Delete(usize, usize),
    Duplicate(usize, usize),
    Truncate(usize),
}

/// Tokens that take parsers to their edges.
#[rustfmt::skip]
const TOKENS: &[&str] = &[
    "nan", "inf", "-inf", "-1", "0", "-0", "1e309", "1e-320", "18446744073709551616",
    "\"", "'", "[", "]", "[[", "]]", "{", "}", "=", ":", ",", ".", "\n", "\r", "\t", "#",
    " ", "\\", "\\n", "\"a\\nb\"", "\0", "\u{e9}", "\u{feff}", "true", "P5", "P2", "255",
    "65535", "4096", "100000", "---", "- ", "*",
];

fn edit() -> impl Strategy<Value = Edit> {
    // Half the edits land in the first 64 bytes, where headers and magic numbers are.
    let pos = prop_oneof![0usize..64, any::<usize>()];
    prop_oneof![
        (pos.clone(), 1u8..=255).prop_map(|(p, m)| Edit::Flip(p, m)),
        (pos.clone(), prop::sample::select(TOKENS))
            .prop_map(|(p, t)| Edit::Insert(p, t.as_bytes().to_vec())),
        (pos.clone(), any::<u8>()).prop_map(|(p, b)| Edit::Insert(p, vec![b])),
        (pos.clone(), 1usize..32).prop_map(|(p, n)| Edit::Delete(p, n)),
        (pos.clone(), 1usize..64).prop_map(|(p, n)| Edit::Duplicate(p, n)),
        pos.prop_map(Edit::Truncate),
    ]
}

fn edits() -> impl Strategy<Value = Vec<Edit>> {
    prop::collection::vec(edit(), 1..6)
}

fn mutate(seed: &[u8], edits: &[Edit]) -> Vec<u8> {
    let mut v = seed.to_vec();
    for e in edits {
        let at = |p: usize, v: &Vec<u8>| p % (v.len() + 1);
        match e {
            Edit::Flip(p, m) if !v.is_empty() => {
                let i = p % v.len();
                v[i] ^= m;
            }
            Edit::Flip(..) => {}
            Edit::Insert(p, bytes) => {
                let i = at(*p, &v);
                v.splice(i..i, bytes.iter().copied());
            }
            Edit::Delete(p, n) => {
                let i = at(*p, &v);
                v.drain(i..(i + n).min(v.len()));
            }
            Edit::Duplicate(p, n) => {
                let i = at(*p, &v);
                let j = (i + n).min(v.len());
                let chunk = v[i..j].to_vec();
                v.splice(j..j, chunk);
            }
            Edit::Truncate(p) => {
                let i = at(*p, &v);
                v.truncate(i);
            }
        }
    }
    v
}

fn shipped(name: &str) -> Vec<u8> {
    std::fs::read(layouts().join(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
}

/// An in-memory loader serving `files` by name; anything else is absent.
fn loader(files: Vec<(String, Vec<u8>)>) -> impl FnMut(&str) -> Result<Vec<u8>, String> {
    move |name: &str| {
        let file = files.iter().find(|(n, _)| n == name);
        file.map(|(_, b)| b.clone())
            .ok_or_else(|| "no such file".into())
    }
}

/// Every key of a parameter file, with a term of each disturbance kind.
const FULL_PARAMS: &str = "[robot]\nwheel_radius = 0.15\nhalf_track = 0.75\ncg_offset = 0.1\n\
    chassis_mass = 30.0\nwheel_mass = 1.0\nchassis_inertia = 15.625\nwheel_inertia = 0.005\n\
    wheel_inertia_diameter = 0.0025\ntorque_constant = 0.5\ntorque_constant_nominal = 0.5\n\
    torque_max = 20.0\nbody_length = 1.2\nbody_width = 1.6\n\
    [controller]\nkp = [70.0, 70.0, 70.0]\nkd = [15.0, 15.0, 15.0]\nki = [25.0, 25.0, 25.0]\n\
    virtual_radius = 1.0\nalpha = 1.0\nafc_filter_time_constant = 0.0\nkanayama_kx = 10.0\n\
    kanayama_ky = 64.0\nkanayama_kphi = 16.0\nkanayama_kv = 50.0\n\
    afc_source = \"estimator\"\nestimator_angle_noise = 0.0\nestimator_disturbance_noise = 20.0\n\
    estimator_torque_noise = 0.2\nafc_guard_ratio = 2.0\nafc_guard_hold = 0.05\n\
    [loop]\ndt = 0.001\nplant_substeps = 2\n\
    [sensor]\nencoder_counts_per_rev = 0\nnoise_seed = 1\nnoise_position = 0.0\n\
    noise_heading = 0.0\nnoise_wheel_speed = 0.0\nnoise_wheel_accel = 0.0\nnoise_torque = 0.0\n\
    one_sample_delay = false\ncurrent_noise = 0.01\ncurrent_offset = 0.0\n\
    [drive]\nfriction_coulomb = 0.5\nfriction_viscous = 0.05\nfriction_smoothing_speed = 0.05\n\
    current_loop_time_constant = 0.001\n\
    [[disturbance]]\nkind = \"step\"\nonset = 1.0\ntorque = [1.0, -1.0]\n\
    [[disturbance]]\nkind = \"harmonic\"\namplitude = [1.0, 1.0]\nomega = 0.4\nphase = [0.0, 3.14]\n\
    [[disturbance]]\nkind = \"pulse\"\nstart = 1.0\nend = 2.0\ntorque = [1.0, 1.0]\n";

#[test]
fn fuzzed_parameter_files_never_panic_and_fail_in_one_line() {
    use wmr_tests::prelude::Params;
    Params::from_toml(FULL_PARAMS).expect("the seed parses");
    let check = |bytes: Vec<u8>| {
        let r = Params::from_toml(&String::from_utf8_lossy(&bytes));
        if let Ok(p) = &r {
            p.validate()
                .map_err(|e| format!("parsed but invalid: {e}"))?;
        }
        one_line("Params::from_toml", &r)
    };
    fuzz(1, prop::collection::vec(any::<u8>(), 0..512), check);
    fuzz(2, edits(), |e| check(mutate(FULL_PARAMS.as_bytes(), &e)));
}

#[test]
fn fuzzed_trajectory_csvs_never_panic_and_fail_in_one_line() {
    use wmr_tests::prelude::{Figure8, Tabulated, Trajectory, parse_csv, write_csv};
    let figure8 = Trajectory::Figure8(Figure8::default());
    let mut seed = String::new();
    write_csv(
        &planner_proc::sample_trajectory(&figure8, 0.01, 0.2),
        &mut seed,
    )
    .unwrap();
    parse_csv(&seed).expect("the seed parses");
    fuzz(3, edits(), |e| {
        let r = parse_csv(&String::from_utf8_lossy(&mutate(seed.as_bytes(), &e)));
        if let Ok(tab) = &r {
            // What the parser accepts keeps the rules the constructor checks.
            Tabulated::new(tab.samples().to_vec())
                .map_err(|e| format!("parsed but breaks the rules: {e}"))?;
        }
        one_line("parse_csv", &r)
    });
}

#[test]
fn fuzzed_layouts_and_map_requests_never_panic_and_fail_in_one_line() {
    use planner_proc::{Layout, layout_from_request};
    let factory = shipped("factory.toml");
    let job = shipped("factory-map-job.toml");
    let map_files = vec![
        ("factory-map.yaml".to_string(), shipped("factory-map.yaml")),
        ("factory-map.pgm".to_string(), shipped("factory-map.pgm")),
    ];
    let check = |bytes: &[u8], files: Vec<(String, Vec<u8>)>| {
        let text = String::from_utf8_lossy(bytes);
        one_line("Layout::from_toml", &Layout::from_toml(&text))?;
        let r = layout_from_request(&text, loader(files));
        if let Ok(l) = &r {
            l.validate()
                .map_err(|e| format!("parsed but invalid: {e}"))?;
        }
        one_line("layout_from_request", &r)
    };
    check(&factory, Vec::new()).unwrap();
    check(&job, map_files.clone()).unwrap();
    fuzz(4, prop::collection::vec(any::<u8>(), 0..512), |b| {
        check(&b, map_files.clone())
    });
    fuzz(5, edits(), |e| check(&mutate(&factory, &e), Vec::new()));
    fuzz(6, edits(), |e| check(&mutate(&job, &e), map_files.clone()));
    // The request's YAML mutated, read through the request.
    let yaml = &map_files[0].1;
    fuzz(7, edits(), |e| {
        let files = vec![
            ("factory-map.yaml".to_string(), mutate(yaml, &e)),
            map_files[1].clone(),
        ];
        check(&job, files)
    });
}

#[test]
fn fuzzed_map_yaml_and_images_never_panic_and_fail_in_one_line() {
    use planner_proc::layout::{PlannerLimits, Pose};
    use planner_proc::mapserver::{MAX_SIDE, MapMeta, decode_image, encode_pgm, layout_from_map};
    use planner_proc::{MapJob, MapRoute};
    let tiny_meta = MapMeta::parse(&String::from_utf8(shipped("tiny-map.yaml")).unwrap()).unwrap();
    let tiny_p2 = shipped("tiny-map.pgm");
    let tiny = decode_image(&tiny_p2).unwrap();
    let seeds = [
        encode_png(tiny.width as u32, tiny.height as u32, &tiny.pixels),
        encode_pgm(&tiny),
        tiny_p2,
        shipped("factory-map.pgm"),
    ];
    let pose = |x, y| Pose { x, y, phi: 0.0 };
    let job = || MapJob {
        start: pose(-4.0, 4.0),
        stations: Vec::new(),
        route: MapRoute::Goal(pose(4.0, 4.0)),
        planner: PlannerLimits::default(),
    };
    let check_image = |bytes: &[u8]| {
        let r = decode_image(bytes);
        if let Ok(img) = &r {
            let (w, h) = (img.width, img.height);
            if !(1..=MAX_SIDE).contains(&w)
                || !(1..=MAX_SIDE).contains(&h)
                || img.pixels.len() != w * h
            {
                return Err(format!(
                    "decoded {w} x {h} with {} pixels",
                    img.pixels.len()
                ));
            }
            one_line("layout_from_map", &layout_from_map(&tiny_meta, img, job()))?;
        }
        one_line("decode_image", &r)
    };
    for seed in &seeds {
        check_image(seed).unwrap();
    }
    let check_yaml = |bytes: &[u8]| {
        let r = MapMeta::parse(&String::from_utf8_lossy(bytes));
        if let Ok(m) = &r {
            let finite = m.resolution.is_finite() && m.origin.iter().all(|v| v.is_finite());
            if !(finite && m.resolution > 0.0 && m.free_thresh < m.occupied_thresh) {
                return Err(format!("parsed but invalid: {m:?}"));
            }
        }
        one_line("MapMeta::parse", &r)
    };
    let yaml = shipped("factory-map.yaml");
    fuzz(8, prop::collection::vec(any::<u8>(), 0..256), |b| {
        check_yaml(&b)
    });
    fuzz(9, edits(), |e| check_yaml(&mutate(&yaml, &e)));
    // Arbitrary bytes behind each magic number, and mutations of each format.
    let magic = prop::sample::select(vec![&b"P5"[..], b"P2", b"\x89PNG\r\n\x1a\n", b""]);
    let rest = prop::collection::vec(any::<u8>(), 0..256);
    fuzz(10, (magic, rest), |(m, rest)| {
        check_image(&[m, rest.as_slice()].concat())
    });
    fuzz(11, (0..seeds.len(), edits()), |(i, e)| {
        check_image(&mutate(&seeds[i], &e))
    });
}
