//! `wmr install`: puts a built stack on a robot PC, or into a staging directory.
//!
//! What goes where (the defaults; `--prefix`, `--config-dir`, `--unit-dir` move them,
//! `--root DIR` puts all of it under DIR with the same paths inside):
//!
//! ```text
//! /usr/local/bin/{wmr,planner-proc,controller-proc,plant-proc,sensor-proc,odrive-emu} 0755
//! /usr/local/share/wmr/layouts/*                 the shipped layouts and maps
//! /usr/local/share/wmr/stack.toml                the commented default config
//! /usr/local/share/wmr/install-manifest.json     what this install wrote
//! /etc/wmr/main.toml                             the config of stack `main` (yours)
//! /etc/systemd/system/wmr@.service               one stack per instance
//! /etc/sysusers.d/wmr.conf                       the service user
//! /etc/udev/rules.d/60-wmr-cpu-dma-latency.rules its group may hold the CPUs awake
//! ```
//!
//! The rules: a file that already holds what would be written is left alone (a second
//! install does nothing); the binaries, data, units and rules are ours and are
//! replaced; a config is yours once you changed it (its content differs from what the
//! manifest says was installed): it is kept and the new one is written beside it as
//! `*.new`. `--uninstall` removes exactly the files and directories the manifest
//! names, keeping a config you changed. `--dry-run` prints every action and writes
//! nothing.

use crate::cli::InstallArgs;
use crate::launch::config::DEFAULT_CONFIG;
use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use shared_types::services::Role;
use std::collections::BTreeSet;
use std::hash::Hasher;
use std::io::Write;
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// The unit as shipped; `wmr install` substitutes its paths and user.
pub const UNIT_TEMPLATE: &str = include_str!("../../systemd/wmr@.service");
/// The udev rule that gives the service group `/dev/cpu_dma_latency`.
pub const UDEV_TEMPLATE: &str = include_str!("../../systemd/60-wmr-cpu-dma-latency.rules");
/// The sysusers.d entry that creates the service user.
pub const SYSUSERS_TEMPLATE: &str = include_str!("../../systemd/wmr.sysusers");

/// The shipped layouts and their maps (built into `wmr`, so a copied release build
/// installs them too).
const LAYOUTS: [(&str, &[u8]); 6] = [
    // The planner's own layout (deploy/layouts/factory.toml links to it).
    ("factory.toml", planner_proc::FACTORY_LAYOUT.as_bytes()),
    (
        "factory-map-job.toml",
        include_bytes!("../../layouts/factory-map-job.toml"),
    ),
    (
        "factory-map.yaml",
        include_bytes!("../../layouts/factory-map.yaml"),
    ),
    (
        "factory-map.pgm",
        include_bytes!("../../layouts/factory-map.pgm"),
    ),
    (
        "tiny-map.yaml",
        include_bytes!("../../layouts/tiny-map.yaml"),
    ),
    ("tiny-map.pgm", include_bytes!("../../layouts/tiny-map.pgm")),
];

/// Name of the manifest, in `<prefix>/share/wmr/`.
pub const MANIFEST_FILE: &str = "install-manifest.json";

/// What an installed file is; decides whether a changed copy is replaced.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Kind {
    /// A program.
    Binary,
    /// Shipped data, units, rules: ours, replaced when they differ.
    Data,
    /// A config: yours once changed, never overwritten then.
    Config,
}

/// One installed file in the manifest.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ManifestFile {
    /// Its path on the target system (without `--root`).
    pub path: PathBuf,
    /// FNV-1a 64 of the content written (hex): tells whether it was changed since.
    pub fingerprint: String,
    /// What it is.
    pub kind: Kind,
}

/// `install-manifest.json`: every file and directory an install created.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Manifest {
    /// The files, by path.
    pub files: Vec<ManifestFile>,
    /// The directories the install created (removed at uninstall when empty).
    pub dirs: Vec<PathBuf>,
}

impl Manifest {
    fn file(&self, path: &Path) -> Option<&ManifestFile> {
        self.files.iter().find(|f| f.path == path)
    }

    fn record(&mut self, path: &Path, bytes: &[u8], kind: Kind) {
        self.files.retain(|f| f.path != path);
        self.files.push(ManifestFile {
            path: path.to_path_buf(),
            fingerprint: fingerprint(bytes),
            kind,
        });
    }
}

/// FNV-1a 64 of `bytes`, as hex.
pub fn fingerprint(bytes: &[u8]) -> String {
    let mut h = fnv::FnvHasher::default();
    h.write(bytes);
    format!("{:016x}", h.finish())
}

/// One file to install.
struct Entry {
    path: PathBuf,
    bytes: Vec<u8>,
    mode: u32,
    kind: Kind,
}

/// The validated settings of one `wmr install`.
struct Install {
    prefix: PathBuf,
    config_dir: PathBuf,
    unit_dir: PathBuf,
    user: String,
    root: Option<PathBuf>,
    from: PathBuf,
    dry_run: bool,
}

impl Install {
    fn from_args(args: &InstallArgs) -> Result<Self> {
        for (flag, p) in [
            ("--prefix", &args.prefix),
            ("--config-dir", &args.config_dir),
            ("--unit-dir", &args.unit_dir),
        ] {
            if !p.is_absolute() {
                bail!("{flag} {}: must be an absolute path", p.display());
            }
        }
        let u = &args.user;
        let valid_user = !u.is_empty()
            && u.len() <= 31
            && u.starts_with(|c: char| c.is_ascii_lowercase() || c == '_')
            && u.chars()
                .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_' || c == '-');
        if !valid_user {
            bail!(
                "--user {}: must be 1-31 characters of [a-z0-9_-], starting with a letter or _",
                u.escape_debug()
            );
        }
        let from = match &args.from {
            Some(d) => d.clone(),
            None => std::env::current_exe()
                .context("cannot locate the wmr binary")?
                .parent()
                .map(Path::to_path_buf)
                .context("cannot locate the wmr binary's directory")?,
        };
        if let Some(root) = &args.root
            && root.is_file()
        {
            bail!("--root {}: is a file, not a directory", root.display());
        }
        Ok(Self {
            prefix: args.prefix.clone(),
            config_dir: args.config_dir.clone(),
            unit_dir: args.unit_dir.clone(),
            user: args.user.clone(),
            root: args.root.clone(),
            from,
            dry_run: args.dry_run,
        })
    }

    /// Where `path` (on the target system) is on this machine.
    fn staged(&self, path: &Path) -> PathBuf {
        match &self.root {
            Some(root) => root.join(path.strip_prefix("/").unwrap_or(path)),
            None => path.to_path_buf(),
        }
    }

    fn share(&self) -> PathBuf {
        self.prefix.join("share/wmr")
    }

    fn manifest_path(&self) -> PathBuf {
        self.share().join(MANIFEST_FILE)
    }

    /// Every file of the install, with its content.
    fn entries(&self) -> Result<Vec<Entry>> {
        let mut out = Vec::new();
        let bin = self.prefix.join("bin");
        // The stack's binaries, and the emulated drive `wmr run --emulate` rehearses on.
        let names = std::iter::once("wmr")
            .chain(Role::START_ORDER.into_iter().map(|r| r.binary()))
            .chain(std::iter::once(crate::launch::emulator::BINARY));
        for name in names {
            let src = self.from.join(name);
            let bytes = std::fs::read(&src).with_context(|| {
                format!(
                    "{}: cannot read (build every binary: cargo build --release --workspace, or name their directory with --from)",
                    src.display()
                )
            })?;
            out.push(Entry {
                path: bin.join(name),
                bytes,
                mode: 0o755,
                kind: Kind::Binary,
            });
        }
        for (name, bytes) in LAYOUTS {
            out.push(Entry {
                path: self.share().join("layouts").join(name),
                bytes: bytes.to_vec(),
                mode: 0o644,
                kind: Kind::Data,
            });
        }
        out.push(Entry {
            path: self.share().join("stack.toml"),
            bytes: DEFAULT_CONFIG.as_bytes().to_vec(),
            mode: 0o644,
            kind: Kind::Data,
        });
        out.push(Entry {
            path: self.config_dir.join("main.toml"),
            bytes: self.config_text("main").into_bytes(),
            mode: 0o644,
            kind: Kind::Config,
        });
        out.push(Entry {
            path: self.unit_dir.join("wmr@.service"),
            bytes: self.unit_text().into_bytes(),
            mode: 0o644,
            kind: Kind::Data,
        });
        out.push(Entry {
            path: PathBuf::from(format!("/etc/sysusers.d/{}.conf", self.user)),
            bytes: SYSUSERS_TEMPLATE
                .replace("u wmr -", &format!("u {} -", self.user))
                .into_bytes(),
            mode: 0o644,
            kind: Kind::Data,
        });
        out.push(Entry {
            path: PathBuf::from("/etc/udev/rules.d/60-wmr-cpu-dma-latency.rules"),
            bytes: UDEV_TEMPLATE
                .replace("GROUP=\"wmr\"", &format!("GROUP=\"{}\"", self.user))
                .into_bytes(),
            mode: 0o644,
            kind: Kind::Data,
        });
        Ok(out)
    }

    /// The config of stack `id`: the default, with the install's paths.
    fn config_text(&self, id: &str) -> String {
        let layouts = self.share().join("layouts");
        let head = format!(
            "# The config of stack `{id}`, run by `systemctl start wmr@{id}` (wmr@.service).\n\
             # Written by `wmr install`; yours to change: a later install keeps your changes\n\
             # and writes its own version beside this file as {id}.toml.new.\n\
             # The shipped layouts are in {}: trajectory = \"layout:{}\".\n\n",
            layouts.display(),
            layouts.join("factory.toml").display()
        );
        let body = DEFAULT_CONFIG
            .replace("id = \"main\"", &format!("id = \"{id}\""))
            .replace(
                "out = \"runs/latest\"      # --out",
                &format!("out = \"/var/lib/wmr/{id}\"  # --out"),
            );
        head + &body
    }

    /// The unit with the install's paths and user.
    fn unit_text(&self) -> String {
        UNIT_TEMPLATE
            .replace(
                "/usr/local/bin/wmr",
                &self.prefix.join("bin/wmr").display().to_string(),
            )
            .replace(
                "/etc/wmr/%i.toml",
                &self.config_dir.join("%i.toml").display().to_string(),
            )
            .replace("User=wmr", &format!("User={}", self.user))
            .replace("Group=wmr", &format!("Group={}", self.user))
            .replace(
                "/etc/sysusers.d/wmr.conf",
                &format!("/etc/sysusers.d/{}.conf", self.user),
            )
    }

    fn read_manifest(&self) -> Result<Option<Manifest>> {
        let path = self.staged(&self.manifest_path());
        match std::fs::read(&path) {
            Ok(bytes) => serde_json::from_slice(&bytes)
                .map(Some)
                .with_context(|| format!("{}: not an install manifest", path.display())),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(e).with_context(|| format!("{}: cannot read", path.display())),
        }
    }

    fn say(&self, verb: &str, path: &Path, extra: &str) {
        let verb = if self.dry_run {
            format!("would {verb}")
        } else {
            verb.to_string()
        };
        crate::outln!("{verb:<16} {}{extra}", self.staged(path).display());
    }

    /// Creates the parents of `path` on the target, recording those it created.
    fn make_dirs(&self, path: &Path, manifest: &mut Manifest) -> Result<()> {
        let mut missing = Vec::new();
        let mut dir = path.parent();
        while let Some(d) = dir {
            if d.as_os_str().is_empty() || d == Path::new("/") || self.staged(d).is_dir() {
                break;
            }
            missing.push(d.to_path_buf());
            dir = d.parent();
        }
        for d in missing.into_iter().rev() {
            self.say("create dir", &d, "");
            if !self.dry_run {
                let staged = self.staged(&d);
                std::fs::create_dir(&staged)
                    .with_context(|| format!("{}: cannot create", staged.display()))?;
                std::fs::set_permissions(&staged, std::fs::Permissions::from_mode(0o755))
                    .with_context(|| format!("{}: cannot set its mode", staged.display()))?;
            }
            if !manifest.dirs.contains(&d) {
                manifest.dirs.push(d);
            }
        }
        Ok(())
    }

    fn write(&self, path: &Path, bytes: &[u8], mode: u32) -> Result<()> {
        if self.dry_run {
            return Ok(());
        }
        let staged = self.staged(path);
        let dir = staged.parent().unwrap_or(Path::new("."));
        let fail = |e: std::io::Error| anyhow::anyhow!("{}: cannot write: {e}", staged.display());
        let mut tmp = tempfile::Builder::new()
            .prefix(".wmr-install-")
            .permissions(std::fs::Permissions::from_mode(mode))
            .tempfile_in(dir)
            .map_err(fail)?;
        tmp.write_all(bytes).map_err(fail)?;
        // The mode again: the umask narrowed the one given at creation.
        tmp.as_file()
            .set_permissions(std::fs::Permissions::from_mode(mode))
            .map_err(fail)?;
        tmp.persist(&staged).map_err(|e| fail(e.error))?;
        Ok(())
    }

    fn install(&self) -> Result<()> {
        let entries = self.entries()?;
        let mut manifest = self.read_manifest()?.unwrap_or_default();
        if let Some(root) = &self.root {
            crate::outln!("staging into {}", root.display());
            if !self.dry_run {
                std::fs::create_dir_all(root)
                    .with_context(|| format!("--root {}: cannot create", root.display()))?;
            }
        }
        for e in &entries {
            self.make_dirs(&e.path, &mut manifest)?;
            let staged = self.staged(&e.path);
            let current = match std::fs::read(&staged) {
                Ok(b) => Some(b),
                Err(err) if err.kind() == std::io::ErrorKind::NotFound => None,
                Err(err) => bail!("{}: cannot read: {err}", staged.display()),
            };
            match current {
                Some(cur) if cur == e.bytes => {
                    self.say("unchanged", &e.path, "");
                    // Still ours, whoever wrote it first.
                    if e.kind != Kind::Config || manifest.file(&e.path).is_some() {
                        manifest.record(&e.path, &e.bytes, e.kind);
                    }
                }
                Some(cur)
                    if e.kind == Kind::Config
                        && manifest
                            .file(&e.path)
                            .is_none_or(|m| m.fingerprint != fingerprint(&cur)) =>
                {
                    // Changed since installed, or never installed by us: yours.
                    let new = PathBuf::from(format!("{}.new", e.path.display()));
                    let staged_new = self.staged(&new);
                    if std::fs::read(&staged_new).is_ok_and(|b| b == e.bytes) {
                        self.say("unchanged", &new, "");
                    } else {
                        self.write(&new, &e.bytes, e.mode)?;
                        self.say("write", &new, "");
                    }
                    crate::outln!(
                        "kept             {} (changed since it was installed); the new version is {}",
                        staged.display(),
                        staged_new.display()
                    );
                    manifest.record(&new, &e.bytes, Kind::Data);
                }
                Some(_) => {
                    self.write(&e.path, &e.bytes, e.mode)?;
                    self.say("update", &e.path, "");
                    manifest.record(&e.path, &e.bytes, e.kind);
                }
                None => {
                    self.write(&e.path, &e.bytes, e.mode)?;
                    self.say("install", &e.path, "");
                    manifest.record(&e.path, &e.bytes, e.kind);
                }
            }
        }
        let manifest_path = self.manifest_path();
        let text = serde_json::to_string_pretty(&manifest).context(MANIFEST_FILE)?;
        self.write(&manifest_path, text.as_bytes(), 0o644)?;
        self.say("write manifest", &manifest_path, "");
        if !self.dry_run {
            self.next_steps();
        }
        Ok(())
    }

    fn next_steps(&self) {
        let bin = self.prefix.join("bin/wmr");
        let cfg = self.config_dir.join("main.toml");
        crate::outln!();
        crate::outln!("next, on the robot PC (as root):");
        crate::outln!(
            "  systemd-sysusers                  # creates the user {}",
            self.user
        );
        crate::outln!(
            "  udevadm control --reload && udevadm trigger --sysname-match=cpu_dma_latency"
        );
        crate::outln!("  $EDITOR {}            # your stack", cfg.display());
        crate::outln!(
            "  sudo -u {} {} check-rt --duration 30   # can this PC hold 1 kHz?",
            self.user,
            bin.display()
        );
        crate::outln!("  systemctl daemon-reload && systemctl enable --now wmr@main");
        crate::outln!("  journalctl -u wmr@main -f");
    }

    fn uninstall(&self) -> Result<()> {
        let Some(manifest) = self.read_manifest()? else {
            bail!(
                "{}: no install manifest (nothing installed with these --prefix/--root)",
                self.staged(&self.manifest_path()).display()
            );
        };
        for f in &manifest.files {
            let staged = self.staged(&f.path);
            let cur = match std::fs::read(&staged) {
                Ok(b) => b,
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                    self.say("already gone", &f.path, "");
                    continue;
                }
                Err(e) => bail!("{}: cannot read: {e}", staged.display()),
            };
            if f.kind == Kind::Config && fingerprint(&cur) != f.fingerprint {
                crate::outln!(
                    "kept             {} (changed since it was installed)",
                    staged.display()
                );
                continue;
            }
            self.say("remove", &f.path, "");
            if !self.dry_run {
                std::fs::remove_file(&staged)
                    .with_context(|| format!("{}: cannot remove", staged.display()))?;
            }
        }
        let manifest_path = self.manifest_path();
        self.say("remove", &manifest_path, "");
        if !self.dry_run {
            std::fs::remove_file(self.staged(&manifest_path)).with_context(|| {
                format!("{}: cannot remove", self.staged(&manifest_path).display())
            })?;
        }
        // Deepest first; one that holds something else stays.
        let dirs: BTreeSet<&PathBuf> = manifest.dirs.iter().collect();
        for d in dirs.into_iter().rev() {
            let staged = self.staged(d);
            if self.dry_run {
                self.say("remove dir", d, " (if empty)");
                continue;
            }
            match std::fs::remove_dir(&staged) {
                Ok(()) => self.say("remove dir", d, ""),
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(_) => self.say("keep dir", d, " (not empty)"),
            }
        }
        Ok(())
    }
}

/// Runs `wmr install`.
pub fn run(args: &InstallArgs) -> Result<ExitCode> {
    let install = Install::from_args(args)?;
    if args.uninstall {
        install.uninstall()?;
    } else {
        install.install()?;
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_unit_takes_the_install_paths_and_user() {
        let i = Install {
            prefix: "/opt/wmr".into(),
            config_dir: "/srv/cfg".into(),
            unit_dir: "/etc/systemd/system".into(),
            user: "robot".into(),
            root: None,
            from: ".".into(),
            dry_run: true,
        };
        let unit = i.unit_text();
        assert!(
            unit.contains(
                "ExecStart=/opt/wmr/bin/wmr run --until-stopped --config /srv/cfg/%i.toml"
            ),
            "{unit}"
        );
        assert!(unit.contains("\nUser=robot\n") && unit.contains("\nGroup=robot\n"));
        assert!(!unit.contains("/usr/local/bin"));
        let cfg = i.config_text("main");
        assert!(cfg.contains("out = \"/var/lib/wmr/main\""), "{cfg}");
        assert!(cfg.contains("layout:/opt/wmr/share/wmr/layouts/factory.toml"));
        // The installed config is a valid stack config.
        let tmp = tempfile::tempdir().unwrap();
        let p = tmp.path().join("main.toml");
        std::fs::write(&p, &cfg).unwrap();
        crate::launch::config::load_config(Some(&p)).unwrap();
    }

    #[test]
    fn the_shipped_unit_keeps_the_rules_of_a_realtime_service() {
        let lines: Vec<&str> = UNIT_TEMPLATE.lines().collect();
        for key in [
            "Type=notify",
            "NotifyAccess=main",
            "Restart=on-failure",
            "KillSignal=SIGINT",
            "KillMode=mixed",
            "LimitMEMLOCK=infinity",
        ] {
            assert!(lines.contains(&key), "{key} missing");
        }
        assert!(!lines.iter().any(|l| l.starts_with("RestrictRealtime=")));
        // Every setting has a comment right above it.
        for (i, l) in lines.iter().enumerate() {
            if l.contains('=') && !l.starts_with('#') {
                assert!(
                    i > 0 && lines[i - 1].starts_with('#'),
                    "line {}: {l} has no comment",
                    i + 1
                );
            }
        }
        // Stopping takes longer than the brake to rest and the ordered stop.
        let t = crate::launch::config::TimingSection::default();
        let stop_s: f64 = lines
            .iter()
            .find_map(|l| l.strip_prefix("TimeoutStopSec="))
            .and_then(|v| v.trim_end_matches('s').parse().ok())
            .unwrap();
        assert!(stop_s > t.brake_timeout_s + 4.0 * t.stop_grace_ms as f64 / 1e3);
    }
}
