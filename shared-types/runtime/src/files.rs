//! The files a process reads and writes around the libraries: inputs read with a size
//! limit (a parameter file, a trajectory CSV, a layout's map), and the report and
//! histograms each process leaves in `--out`, written so that none is half-written.
//!
//! Errors here (and in the rest of the runtime) carry their cause as a typed field and
//! print it in their message, once: `--params p.toml: cannot read: No such file or
//! directory (os error 2)`.

use shared_types::params::{ParamError, Params};
use shared_types::trajectory::{Circle, Figure8, Trajectory, TrajectoryError, parse_csv};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Largest parameter or config file read (bytes).
pub const MAX_PARAMS_BYTES: u64 = 1 << 20;
/// Largest trajectory file read (bytes): 1 200 s at 1 kHz with long numbers.
pub const MAX_TRAJECTORY_BYTES: u64 = 512 << 20;
/// Largest map image or map YAML a layout request may name (bytes).
pub const MAX_MAP_BYTES: u64 = 64 << 20;

/// Why a file could not be read (the caller names the file).
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The OS refused (missing, no permission, ...).
    #[error("cannot read: {0}")]
    Io(std::io::Error),
    /// A device, a FIFO, a directory: refused before reading.
    #[error("not a regular file")]
    NotAFile,
    /// Larger than the reader accepts.
    #[error("file is {len} bytes, larger than the limit of {limit}")]
    TooLarge {
        /// Its size.
        len: u64,
        /// The limit.
        limit: u64,
    },
    /// Not text.
    #[error("not UTF-8 text")]
    NotUtf8,
}

/// An input that could not be used: its name as the user gave it (`--params FILE`,
/// `--config FILE: scenario.trajectory`), then why.
#[derive(Debug, thiserror::Error)]
pub enum InputError {
    /// The file could not be read.
    #[error("{name}: {cause}")]
    Read {
        /// The input's name.
        name: String,
        /// Why.
        cause: ReadError,
    },
    /// The parameter file is not valid.
    #[error("{name}: {cause}")]
    Params {
        /// The input's name.
        name: String,
        /// Why.
        cause: ParamError,
    },
    /// The trajectory file is not valid.
    #[error("{name}: {cause}")]
    Trajectory {
        /// The input's name.
        name: String,
        /// Why.
        cause: TrajectoryError,
    },
}

/// A report or histogram that could not be written.
#[derive(Debug, thiserror::Error)]
#[error("{}: {cause}", path.display())]
pub struct WriteError {
    /// The file (or directory).
    pub path: PathBuf,
    /// The OS error.
    pub cause: std::io::Error,
}

/// Reads a file of at most `limit` bytes; what is not a regular file (`/dev/zero`, a
/// FIFO) is refused before reading.
pub fn read_bytes(path: &Path, limit: u64) -> Result<Vec<u8>, ReadError> {
    let meta = std::fs::metadata(path).map_err(ReadError::Io)?;
    if !meta.is_file() {
        return Err(ReadError::NotAFile);
    }
    if meta.len() > limit {
        return Err(ReadError::TooLarge {
            len: meta.len(),
            limit,
        });
    }
    std::fs::read(path).map_err(ReadError::Io)
}

/// Reads a UTF-8 text file of at most `limit` bytes (see [`read_bytes`]).
pub fn read_text(path: &Path, limit: u64) -> Result<String, ReadError> {
    String::from_utf8(read_bytes(path, limit)?).map_err(|_| ReadError::NotUtf8)
}

/// A loader for the files a layout request names: paths relative to `request`'s
/// directory, at most [`MAX_MAP_BYTES`] each.
pub fn request_loader(request: &Path) -> impl FnMut(&str) -> Result<Vec<u8>, String> + use<> {
    let dir = request.parent().map(Path::to_path_buf).unwrap_or_default();
    move |name: &str| read_bytes(&dir.join(name), MAX_MAP_BYTES).map_err(|e| e.to_string())
}

/// Reads and validates the parameter file named `name` (a flag or a config key), or
/// the defaults without one.
pub fn load_params_as(path: Option<&Path>, name: &str) -> Result<Params, InputError> {
    let Some(path) = path else {
        return Ok(Params::default());
    };
    let name = format!("{name} {}", path.display());
    let text = read_text(path, MAX_PARAMS_BYTES).map_err(|cause| InputError::Read {
        name: name.clone(),
        cause,
    })?;
    Params::from_toml(&text).map_err(|cause| InputError::Params { name, cause })
}

/// [`load_params_as`] for the `--params` flag.
pub fn load_params(path: Option<&Path>) -> Result<Params, InputError> {
    load_params_as(path, "--params")
}

/// `params` with the real robot of `--plant-params FILE` (see
/// [`Params::with_plant_file`]); `params` unchanged without it.
pub fn load_plant_params(params: Params, path: Option<&Path>) -> Result<Params, InputError> {
    let Some(path) = path else {
        return Ok(params);
    };
    let name = format!("--plant-params {}", path.display());
    let text = read_text(path, MAX_PARAMS_BYTES).map_err(|cause| InputError::Read {
        name: name.clone(),
        cause,
    })?;
    params
        .with_plant_file(&text)
        .map_err(|cause| InputError::Params { name, cause })
}

/// Resolves a `--trajectory` value: `figure8`, `circle`, or a trajectory CSV file.
pub fn load_trajectory(name: &str) -> Result<Trajectory, InputError> {
    load_trajectory_as(name, "--trajectory")
}

/// [`load_trajectory`], naming the value `label` (a flag or a config key) in errors.
pub fn load_trajectory_as(name: &str, label: &str) -> Result<Trajectory, InputError> {
    match name {
        "figure8" => Ok(Trajectory::Figure8(Figure8::default())),
        "circle" => Ok(Trajectory::Circle(Circle::default())),
        file => {
            let name = format!("{label} {file}");
            let text = read_text(Path::new(file), MAX_TRAJECTORY_BYTES).map_err(|cause| {
                InputError::Read {
                    name: name.clone(),
                    cause,
                }
            })?;
            parse_csv(&text)
                .map(Trajectory::Tabulated)
                .map_err(|cause| InputError::Trajectory { name, cause })
        }
    }
}

/// The OS error inside `e` without the temporary file's path that `tempfile` appends
/// (`... at path "/dir/.wmr-XXXX.tmp"`): the caller names the file being written, once.
fn os_error(e: std::io::Error) -> std::io::Error {
    if e.raw_os_error().is_some() {
        return e;
    }
    let text = e.to_string();
    match text.find(" at path ") {
        Some(i) => std::io::Error::new(e.kind(), text[..i].to_string()),
        None => e,
    }
}

/// Writes `bytes` to `dir/name` through a temporary name in the same directory, so a
/// reader never sees it half-written.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), WriteError> {
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty());
    let dir = dir.unwrap_or(Path::new("."));
    let fail = |cause| WriteError {
        path: path.to_path_buf(),
        cause: os_error(cause),
    };
    let mut tmp = tempfile::Builder::new()
        .prefix(".wmr-")
        .suffix(".tmp")
        .tempfile_in(dir)
        .map_err(fail)?;
    tmp.write_all(bytes).map_err(fail)?;
    tmp.persist(path).map_err(|e| fail(e.error))?;
    Ok(())
}

/// Writes a process's report into `dir`: `<role>.json` and one `<name>.hgrm` per
/// histogram, each whole or not at all.
pub fn write_report<R: serde::Serialize>(
    dir: &Path,
    role: shared_types::services::Role,
    report: &R,
    histograms: &[(&str, &super::latency::LatencyHistogram)],
) -> Result<(), WriteError> {
    std::fs::create_dir_all(dir).map_err(|cause| WriteError {
        path: dir.to_path_buf(),
        cause,
    })?;
    for (name, h) in histograms {
        write_atomic(&dir.join(format!("{name}.hgrm")), h.to_hgrm().as_bytes())?;
    }
    let path = dir.join(role.report_file());
    let text = serde_json::to_string_pretty(report).map_err(|e| WriteError {
        path: path.clone(),
        cause: e.into(),
    })?;
    write_atomic(&path, text.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn devices_and_fifos_are_refused_without_being_read() {
        let e = read_text(Path::new("/dev/zero"), MAX_PARAMS_BYTES).unwrap_err();
        assert_eq!(e.to_string(), "not a regular file");
    }

    #[test]
    fn a_missing_file_names_the_input_and_the_os_error_once() {
        let e = load_params(Some(Path::new("/nonexistent/p.toml"))).unwrap_err();
        assert_eq!(
            e.to_string(),
            "--params /nonexistent/p.toml: cannot read: No such file or directory (os error 2)"
        );
    }

    #[test]
    fn an_atomic_write_replaces_the_file_and_leaves_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.json");
        write_atomic(&path, b"one").unwrap();
        write_atomic(&path, b"two").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"two");
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().flatten().collect();
        assert_eq!(names.len(), 1);
    }
}
