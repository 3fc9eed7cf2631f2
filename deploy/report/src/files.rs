//! Files a command writes: each to a temporary name in the same directory and renamed
//! into place (`tempfile`), so a reader never sees half a file and a failure leaves
//! nothing behind.

use anyhow::{Context, Result, bail};
use std::path::Path;

/// Writes `bytes` to `path` whole or not at all; a directory in the way is refused
/// before anything is written.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    if path.is_dir() {
        bail!("{}: is a directory", path.display());
    }
    wmr_runtime::files::write_atomic(path, bytes)
        .map_err(|e| anyhow::anyhow!("{}: cannot write: {}", path.display(), e.cause))
}

/// Bytes free for an unprivileged writer on the file system holding `dir`.
pub fn free_space(dir: &Path) -> Option<u64> {
    let st = rustix::fs::statvfs(dir).ok()?;
    Some(st.f_bavail * st.f_frsize)
}

/// What a recording takes on disk: about 35 MB a minute of run (`run.mcap`, zstd).
pub const RECORDING_BYTES_PER_S: f64 = 35e6 / 60.0;

/// A warning when the file system of `dir` has less room than a recording of
/// `seconds` of run needs (`None`: a run until stopped, warned about when less than
/// ten minutes' worth is free); `None` when there is room, or the room is unknown.
pub fn space_warning(dir: &Path, seconds: Option<f64>) -> Option<String> {
    let free = free_space(dir)?;
    let mb = |b: f64| b / 1e6;
    match seconds {
        Some(s) => {
            let need = s * RECORDING_BYTES_PER_S;
            ((free as f64) < need).then(|| {
                format!(
                    "{}: {:.0} MB free, a recording of {s:.0} s needs about {:.0} MB (35 MB a minute); it will stop when the disk is full, keeping what it wrote",
                    dir.display(),
                    mb(free as f64),
                    mb(need)
                )
            })
        }
        None => {
            let lasts = free as f64 / RECORDING_BYTES_PER_S;
            (lasts < 600.0).then(|| {
                format!(
                    "{}: {:.0} MB free, room for about {:.0} s of recording (35 MB a minute); it will stop when the disk is full, keeping what it wrote",
                    dir.display(),
                    mb(free as f64),
                    lasts
                )
            })
        }
    }
}

/// Creates an output directory (and its parents).
pub fn create_out_dir(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("--out {}: cannot create", dir.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_directory_in_the_way_is_refused_and_nothing_is_left_beside_it() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("traj.csv");
        std::fs::create_dir_all(&target).unwrap();
        let e = write_atomic(&target, b"x").unwrap_err();
        assert!(format!("{e:#}").contains("is a directory"), "{e:#}");
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .flatten()
            .map(|e| e.file_name())
            .collect();
        assert_eq!(names, ["traj.csv"]);
    }

    #[test]
    fn a_write_into_a_missing_directory_names_the_file_and_the_cause_once() {
        let e = write_atomic(Path::new("/nonexistent-dir/x.json"), b"x").unwrap_err();
        assert_eq!(
            format!("{e:#}"),
            "/nonexistent-dir/x.json: cannot write: No such file or directory (os error 2)"
        );
    }
}
