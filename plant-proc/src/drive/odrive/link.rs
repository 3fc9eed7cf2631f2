//! The byte link to the drive: the trait the driver speaks through, and the serial
//! port that carries it on a robot (USB CDC or a UART).

use super::*;

/// A byte link to the drive: a serial port, or anything else that carries lines. It is
/// `Send`: the reconnect thread opens and configures a link and hands it to the tick.
pub trait Link: Send {
    /// Writes all of `bytes`.
    fn send(&mut self, bytes: &[u8]) -> io::Result<()>;
    /// The next line (without `\n`) into `out`, waiting at most `timeout`; `Ok(None)`
    /// on timeout. A line longer than `out` is returned cut, with its length beyond.
    fn line(&mut self, out: &mut [u8], timeout: Duration) -> io::Result<Option<usize>>;
    /// Drops whatever has arrived and not been read.
    fn discard(&mut self) -> io::Result<()>;
}

/// A serial port, read line by line through a fixed buffer.
pub struct SerialLink {
    port: serialport::TTYPort,
    buf: [u8; 512],
    len: usize,
}

impl SerialLink {
    /// Opens `path` at `baud`, raw, 8N1, exclusive.
    pub fn open(path: &str, baud: u32) -> Result<Self, serialport::Error> {
        let port = serialport::new(path, baud)
            // The crate's default is a zero timeout; every read sets its own anyway.
            .timeout(Duration::from_millis(10))
            .open_native()?;
        Ok(Self {
            port,
            buf: [0; 512],
            len: 0,
        })
    }
}

impl Link for SerialLink {
    fn send(&mut self, bytes: &[u8]) -> io::Result<()> {
        self.port.write_all(bytes)
    }
    fn line(&mut self, out: &mut [u8], timeout: Duration) -> io::Result<Option<usize>> {
        let start = Instant::now();
        loop {
            if let Some(nl) = self.buf[..self.len].iter().position(|&b| b == b'\n') {
                let n = nl.min(out.len());
                out[..n].copy_from_slice(&self.buf[..n]);
                self.buf.copy_within(nl + 1..self.len, 0);
                self.len -= nl + 1;
                return Ok(Some(nl));
            }
            if self.len == self.buf.len() {
                // No newline in a full buffer: not the drive's answer; drop it.
                self.len = 0;
                return Ok(Some(self.buf.len()));
            }
            let left = timeout.saturating_sub(start.elapsed());
            if left.is_zero() {
                return Ok(None);
            }
            serialport::SerialPort::set_timeout(&mut self.port, left).map_err(io::Error::other)?;
            match self.port.read(&mut self.buf[self.len..]) {
                Ok(0) => return Err(io::ErrorKind::UnexpectedEof.into()),
                Ok(n) => self.len += n,
                Err(e) if e.kind() == io::ErrorKind::TimedOut => return Ok(None),
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e),
            }
        }
    }
    fn discard(&mut self) -> io::Result<()> {
        self.len = 0;
        serialport::SerialPort::clear(&self.port, serialport::ClearBuffer::Input)
            .map_err(io::Error::other)
    }
}

/// Opens a serial port for an [`ODrive`].
pub fn open_serial(cfg: &ODriveConfig) -> Result<SerialLink, ODriveError> {
    SerialLink::open(&cfg.port, cfg.baud).map_err(|e| ODriveError::Open {
        port: cfg.port.clone(),
        cause: e.description,
    })
}
