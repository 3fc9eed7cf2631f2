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
    shared_types::runtime::files::write_atomic(path, bytes)
        .map_err(|e| anyhow::anyhow!("{}: cannot write: {}", path.display(), e.cause))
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
