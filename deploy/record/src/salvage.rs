//! A recording that cannot be written any further (the disk is full, the device is
//! gone) keeps what it has: the file is cut at the end of its last complete record and
//! closed with an MCAP data-end record and a footer without a summary section. MCAP
//! readers read such a file from the start (the summary is an index, not data), so
//! every message in its complete chunks stays readable.
//!
//! Two things make the close possible on a full disk. [`GuardedFile`] keeps space
//! reserved beyond the end of the file (`fallocate` with `FALLOC_FL_KEEP_SIZE`), so
//! the few dozen bytes of the close always fit; and after the first failed write it
//! refuses every later one, so nothing (the MCAP writer's own clean-up included) can
//! append half a record after the point where writing stopped. It also stops short of
//! the last [`KEEP_FREE`] bytes of the file system, so the run's own figures, written
//! at its end, still fit.

use rustix::fs::{FallocateFlags, fallocate, fstatvfs};
use rustix::io::Errno;
use std::fs::File;
use std::io::{self, Read, Seek, SeekFrom, Write};
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// Space kept reserved beyond the end of the file (bytes): more than the close needs.
const RESERVE: u64 = 256 << 10;
/// Space the recording leaves free on its file system (bytes): room for what the run
/// writes at its end (the processes' reports, the summary, the report's pictures), so
/// a recording that fills the disk costs the run none of its figures.
pub const KEEP_FREE: u64 = 1 << 20;
/// How far ahead the reservation is extended each time (bytes).
const STEP: u64 = 8 << 20;

/// The file a recording is written to, with space reserved ahead of it; poisoned (every
/// write refused) after the first failure.
#[derive(Debug)]
pub struct GuardedFile {
    file: File,
    pos: u64,
    /// The reservation ends here; `None` where the file system cannot reserve.
    reserved_end: Option<u64>,
    poisoned: Arc<AtomicBool>,
    /// The error that poisoned it.
    error: Option<io::Error>,
}

impl GuardedFile {
    /// Wraps a new, empty `file`, reserving the first stretch; `poisoned` is shared with
    /// the owner, which can stop every later write.
    pub fn new(file: File, poisoned: Arc<AtomicBool>) -> Self {
        let mut g = Self {
            file,
            pos: 0,
            reserved_end: Some(0),
            poisoned,
            error: None,
        };
        // Without room for the first stretch the recording would not get far; the first
        // write reports it.
        let _ = g.reserve_for(0);
        g
    }

    /// Makes sure a write of `len` bytes leaves [`RESERVE`] reserved beyond it: extends
    /// the reservation by a [`STEP`] ahead, or, short of space for that, by just enough.
    /// Fails when not even that fits (the disk is full).
    fn reserve_for(&mut self, len: u64) -> io::Result<()> {
        let Some(end) = self.reserved_end else {
            return Ok(());
        };
        let need = self.pos + len + RESERVE;
        if need <= end {
            return Ok(());
        }
        match self.reserve_to(end, need + STEP) {
            Err(e) if e.raw_os_error() == Some(Errno::NOSPC.raw_os_error()) => {
                self.reserve_to(end, need)
            }
            r => r,
        }
    }

    /// Extends the reservation from `end` to `want`, unless that would leave less than
    /// [`KEEP_FREE`] on the file system: then the disk counts as full.
    fn reserve_to(&mut self, end: u64, want: u64) -> io::Result<()> {
        if let Ok(st) = fstatvfs(&self.file) {
            let free = st.f_bavail * st.f_frsize;
            if free < (want - end) + KEEP_FREE {
                return Err(Errno::NOSPC.into());
            }
        }
        match fallocate(&self.file, FallocateFlags::KEEP_SIZE, end, want - end) {
            Ok(()) => {
                self.reserved_end = Some(want);
                Ok(())
            }
            // The file system cannot reserve: write without a reservation.
            Err(Errno::OPNOTSUPP | Errno::NOSYS) => {
                self.reserved_end = None;
                Ok(())
            }
            Err(e) => Err(e.into()),
        }
    }

    fn fail(&mut self, e: io::Error) -> io::Error {
        self.poisoned.store(true, Ordering::SeqCst);
        let out = io::Error::new(e.kind(), e.to_string());
        self.error.get_or_insert(e);
        out
    }

    /// The file, for closing it after a failure.
    pub fn into_file(self) -> File {
        self.file
    }
}

impl Write for GuardedFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        if self.poisoned.load(Ordering::SeqCst) {
            return Err(io::Error::other(
                "the recording stopped after a write failed",
            ));
        }
        // Keep the reserve ahead of what is written: when it cannot grow, the disk is
        // full, and writing stops here with the reserve still in place for the close.
        if let Err(e) = self.reserve_for(buf.len() as u64) {
            return Err(self.fail(e));
        }
        match self.file.write(buf) {
            Ok(n) => {
                self.pos += n as u64;
                Ok(n)
            }
            Err(e) => Err(self.fail(e)),
        }
    }

    fn flush(&mut self) -> io::Result<()> {
        if self.poisoned.load(Ordering::SeqCst) {
            return Err(io::Error::other(
                "the recording stopped after a write failed",
            ));
        }
        self.file.flush().map_err(|e| self.fail(e))
    }
}

impl Seek for GuardedFile {
    fn seek(&mut self, to: SeekFrom) -> io::Result<u64> {
        let p = self.file.seek(to)?;
        self.pos = p;
        Ok(p)
    }
}

/// What a salvaged recording kept.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Salvaged {
    /// The file's size after the close (bytes).
    pub bytes: u64,
    /// Complete chunks kept.
    pub chunks: u64,
    /// The log time of the last message in them (ns), if any.
    pub last_log_time: Option<u64>,
}

const OP_CHUNK: u8 = 0x06;
const OP_DATA_END: u8 = 0x0F;
const OP_FOOTER: u8 = 0x02;

/// Cuts the MCAP file at `path` after its last complete record and closes it (data end,
/// footer without summary, magic). A file already closed is left as it is.
pub fn salvage(path: &Path) -> io::Result<Salvaged> {
    let mut file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open(path)?;
    let mut bytes = Vec::new();
    file.read_to_end(&mut bytes)?;
    let magic = mcap::MAGIC;
    if !bytes.starts_with(magic) {
        return Err(io::Error::other("not an MCAP file (no magic at its start)"));
    }
    let mut at = magic.len();
    let mut out = Salvaged::default();
    let mut closed = false;
    // A record: opcode (1 byte), length (u64, little-endian), body.
    while at + 9 <= bytes.len() {
        let op = bytes[at];
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().expect("8 bytes"));
        let body = at + 9;
        let Some(end) = usize::try_from(len).ok().and_then(|l| body.checked_add(l)) else {
            break;
        };
        if end > bytes.len() {
            break;
        }
        match op {
            // A chunk's body opens with its message start and end times.
            OP_CHUNK if len >= 16 => {
                out.chunks += 1;
                let end_time =
                    u64::from_le_bytes(bytes[body + 8..body + 16].try_into().expect("8 bytes"));
                out.last_log_time = Some(end_time);
            }
            OP_DATA_END | OP_FOOTER => closed = true,
            _ => {}
        }
        at = end;
        if closed {
            break;
        }
    }
    if closed && bytes[at..].ends_with(magic) {
        out.bytes = bytes.len() as u64;
        return Ok(out);
    }
    let mut close = Vec::with_capacity(64);
    close.push(OP_DATA_END);
    close.extend_from_slice(&4u64.to_le_bytes());
    close.extend_from_slice(&0u32.to_le_bytes()); // data section CRC: not computed
    close.push(OP_FOOTER);
    close.extend_from_slice(&20u64.to_le_bytes());
    close.extend_from_slice(&0u64.to_le_bytes()); // summary start: none
    close.extend_from_slice(&0u64.to_le_bytes()); // summary offset start: none
    close.extend_from_slice(&0u32.to_le_bytes()); // summary CRC: not computed
    close.extend_from_slice(magic);
    file.set_len(at as u64)?;
    file.seek(SeekFrom::Start(at as u64))?;
    file.write_all(&close)?;
    file.sync_all()?;
    out.bytes = (at + close.len()) as u64;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn recording(dir: &Path, messages: u64) -> std::path::PathBuf {
        let path = dir.join("r.mcap");
        let mut w = mcap::WriteOptions::new()
            .chunk_size(Some(1024))
            .create(std::io::BufWriter::new(File::create(&path).unwrap()))
            .unwrap();
        let schema = w.add_schema("S", "jsonschema", b"{}").unwrap();
        let ch = w
            .add_channel(schema, "/t", "json", &Default::default())
            .unwrap();
        for i in 0..messages {
            let header = mcap::records::MessageHeader {
                channel_id: ch,
                sequence: i as u32,
                log_time: i * 1000,
                publish_time: i * 1000,
            };
            w.write_to_known_channel(&header, format!("{{\"seq\": {i}}}").as_bytes())
                .unwrap();
        }
        w.finish().unwrap();
        path
    }

    fn count(path: &Path) -> u64 {
        let bytes = std::fs::read(path).unwrap();
        let mut n = 0;
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            m.unwrap();
            n += 1;
        }
        n
    }

    #[test]
    fn a_recording_cut_mid_record_keeps_every_complete_chunk_and_reads_again() {
        let dir = tempfile::tempdir().unwrap();
        let path = recording(dir.path(), 2000);
        let full = std::fs::metadata(&path).unwrap().len();
        // Cut it in the middle, as a full disk would: the footer, the summary and part
        // of the data are gone.
        let cut = full * 3 / 5;
        std::fs::OpenOptions::new()
            .write(true)
            .open(&path)
            .unwrap()
            .set_len(cut)
            .unwrap();
        assert!(
            mcap::MessageStream::new(&std::fs::read(&path).unwrap())
                .unwrap()
                .any(|m| m.is_err())
        );
        let s = salvage(&path).unwrap();
        assert!(s.chunks > 10, "{s:?}");
        let n = count(&path);
        assert!(n > 500 && n < 2000, "{n} messages kept");
        // The last message kept is the last of the last complete chunk.
        assert_eq!(s.last_log_time, Some((n - 1) * 1000));
        assert_eq!(s.bytes, std::fs::metadata(&path).unwrap().len());
        // A closed file is left as it is.
        assert_eq!(salvage(&path).unwrap(), s);
    }

    #[test]
    fn a_poisoned_file_refuses_every_later_write() {
        let dir = tempfile::tempdir().unwrap();
        let flag = Arc::new(AtomicBool::new(false));
        let mut g = GuardedFile::new(File::create(dir.path().join("x")).unwrap(), flag.clone());
        g.write_all(b"abc").unwrap();
        flag.store(true, Ordering::SeqCst);
        assert!(g.write_all(b"def").is_err());
        assert_eq!(std::fs::read(dir.path().join("x")).unwrap(), b"abc");
    }
}
