//! The two messages of a baseline chain, sized like the stack's own, and their
//! little-endian encoding for UDP and Zenoh (iceoryx2 moves the structs as they are,
//! DDS encodes them as CDR).

use iceoryx2::prelude::*;

/// Sequence number of the stop marker the source sends after its last tick.
pub const STOP_SEQ: u64 = u64::MAX;

/// Largest encoded message; UDP receive buffers are larger to detect oversize datagrams.
pub const MAX_WIRE: usize = 128;

/// Source -> relay message: 128 bytes, the size of the stack's sensor sample.
#[derive(Debug, Clone, Copy, ZeroCopySend, serde::Serialize, serde::Deserialize)]
#[repr(C)]
#[type_name("WmrBaselineSourceV1")]
pub struct SourceMsg {
    pub seq: u64,
    /// `CLOCK_MONOTONIC` ns taken just before the source sent the message.
    pub stamp_ns: u64,
    pub payload: [f64; 14],
}

/// Relay -> sink message: 48 bytes, the size of the stack's torque command.
#[derive(Debug, Clone, Copy, ZeroCopySend, serde::Serialize, serde::Deserialize)]
#[repr(C)]
#[type_name("WmrBaselineRelayV1")]
pub struct RelayMsg {
    pub seq: u64,
    /// The source's stamp, echoed.
    pub stamp_ns: u64,
    pub payload: [f64; 4],
}

// The sizes are the point of the baseline; fail the build if the layout drifts.
const _: () = assert!(size_of::<SourceMsg>() == 128);
const _: () = assert!(size_of::<RelayMsg>() == 48);

/// Little-endian encoding for the UDP transport (iceoryx2 moves the structs as they are).
pub trait Wire: Sized + Copy {
    const SIZE: usize;
    /// Writes the message into `buf[..Self::SIZE]`.
    fn encode(&self, buf: &mut [u8]);
    /// Reads a message; `None` when `buf` is not exactly `Self::SIZE` bytes.
    fn decode(buf: &[u8]) -> Option<Self>;
}

fn put_u64(buf: &mut [u8], offset: usize, value: u64) {
    buf[offset..offset + 8].copy_from_slice(&value.to_le_bytes());
}

fn get_u64(buf: &[u8], offset: usize) -> u64 {
    let mut bytes = [0u8; 8];
    bytes.copy_from_slice(&buf[offset..offset + 8]);
    u64::from_le_bytes(bytes)
}

fn encode_frame(buf: &mut [u8], seq: u64, stamp_ns: u64, payload: &[f64]) {
    put_u64(buf, 0, seq);
    put_u64(buf, 8, stamp_ns);
    for (i, v) in payload.iter().enumerate() {
        put_u64(buf, 16 + 8 * i, v.to_bits());
    }
}

fn decode_frame(buf: &[u8], payload: &mut [f64]) -> (u64, u64) {
    for (i, v) in payload.iter_mut().enumerate() {
        *v = f64::from_bits(get_u64(buf, 16 + 8 * i));
    }
    (get_u64(buf, 0), get_u64(buf, 8))
}

impl Wire for SourceMsg {
    const SIZE: usize = size_of::<SourceMsg>();
    fn encode(&self, buf: &mut [u8]) {
        encode_frame(buf, self.seq, self.stamp_ns, &self.payload);
    }
    fn decode(buf: &[u8]) -> Option<Self> {
        if buf.len() != Self::SIZE {
            return None;
        }
        let mut payload = [0.0; 14];
        let (seq, stamp_ns) = decode_frame(buf, &mut payload);
        Some(Self {
            seq,
            stamp_ns,
            payload,
        })
    }
}

impl Wire for RelayMsg {
    const SIZE: usize = size_of::<RelayMsg>();
    fn encode(&self, buf: &mut [u8]) {
        encode_frame(buf, self.seq, self.stamp_ns, &self.payload);
    }
    fn decode(buf: &[u8]) -> Option<Self> {
        if buf.len() != Self::SIZE {
            return None;
        }
        let mut payload = [0.0; 4];
        let (seq, stamp_ns) = decode_frame(buf, &mut payload);
        Some(Self {
            seq,
            stamp_ns,
            payload,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_survive_the_wire_and_other_lengths_are_refused() {
        let s = SourceMsg {
            seq: 7,
            stamp_ns: 123_456_789,
            payload: std::array::from_fn(|i| i as f64 * -0.5),
        };
        let mut buf = [0u8; MAX_WIRE + 1];
        s.encode(&mut buf[..SourceMsg::SIZE]);
        let back = SourceMsg::decode(&buf[..SourceMsg::SIZE]).expect("decodes");
        assert_eq!(
            (back.seq, back.stamp_ns, back.payload),
            (s.seq, s.stamp_ns, s.payload)
        );
        assert!(SourceMsg::decode(&buf[..SourceMsg::SIZE - 1]).is_none());
        assert!(SourceMsg::decode(&buf[..SourceMsg::SIZE + 1]).is_none());

        let r = RelayMsg {
            seq: STOP_SEQ,
            stamp_ns: 1,
            payload: [1.0, f64::MIN, f64::MAX, -0.0],
        };
        r.encode(&mut buf[..RelayMsg::SIZE]);
        let back = RelayMsg::decode(&buf[..RelayMsg::SIZE]).expect("decodes");
        assert_eq!(back.seq, STOP_SEQ);
        assert_eq!(back.payload.map(f64::to_bits), r.payload.map(f64::to_bits));
        assert!(RelayMsg::decode(&buf[..SourceMsg::SIZE]).is_none());
    }
}
