//! XCDR1 ("plain CDR") encode and decode, with the RTPS encapsulation header.
//!
//! The serde side is cdr-encoding, the same crate RustDDS uses for ros2-client topics, so the
//! bytes here are the bytes on the DDS wire and in rosbag2 MCAP files. Alignment is relative to
//! the first byte after the 4-byte header, as XCDR1 requires.

use byteorder::{BigEndian, LittleEndian};
use serde::{Serialize, de::DeserializeOwned};

/// `CDR_LE` encapsulation: representation id 0x0001, options 0.
pub const HEADER_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];
/// `CDR_BE` encapsulation: representation id 0x0000, options 0.
pub const HEADER_BE: [u8; 4] = [0x00, 0x00, 0x00, 0x00];

/// Default bound on one message's size, before decoding it.
pub const DEFAULT_MAX_MESSAGE_BYTES: usize = 256 << 20;

#[derive(Debug, thiserror::Error)]
pub enum CdrError {
    #[error("CDR message too short for its 4-byte encapsulation header ({0} bytes)")]
    NoHeader(usize),
    #[error("unsupported CDR encapsulation {0:02x?}: only plain CDR (XCDR1) LE/BE is read")]
    UnsupportedEncapsulation([u8; 2]),
    #[error("CDR message of {size} bytes exceeds the limit of {limit} bytes")]
    TooLarge { size: usize, limit: usize },
    #[error("malformed CDR payload: {0}")]
    Malformed(#[from] cdr_encoding::Error),
    #[error("{0} bytes left over after the CDR message")]
    TrailingBytes(usize),
}

/// Serialises `msg` as little-endian CDR with its encapsulation header.
pub fn encode<M: Serialize>(msg: &M) -> Result<Vec<u8>, CdrError> {
    let mut out = Vec::with_capacity(64);
    encode_into(msg, &mut out)?;
    Ok(out)
}

/// As [`encode`], appending to `out` (which is cleared first) so a caller can reuse its buffer.
pub fn encode_into<M: Serialize>(msg: &M, out: &mut Vec<u8>) -> Result<(), CdrError> {
    out.clear();
    out.extend_from_slice(&HEADER_LE);
    cdr_encoding::to_writer::<M, LittleEndian, _>(&mut *out, msg)?;
    Ok(())
}

/// Serialises `msg` as CDR without the encapsulation header (what ros2-client hands RustDDS).
pub fn encode_payload<M: Serialize>(msg: &M) -> Result<Vec<u8>, CdrError> {
    Ok(cdr_encoding::to_vec::<M, LittleEndian>(msg)?)
}

/// Decodes a CDR message with its encapsulation header, in either byte order.
///
/// Up to 3 trailing bytes are accepted (RTPS pads payloads to a multiple of 4); more is an error.
pub fn decode<M: DeserializeOwned>(bytes: &[u8]) -> Result<M, CdrError> {
    decode_limited(bytes, DEFAULT_MAX_MESSAGE_BYTES)
}

/// As [`decode`], refusing messages larger than `max_bytes` before looking inside.
pub fn decode_limited<M: DeserializeOwned>(bytes: &[u8], max_bytes: usize) -> Result<M, CdrError> {
    if bytes.len() > max_bytes {
        return Err(CdrError::TooLarge { size: bytes.len(), limit: max_bytes });
    }
    let (header, payload) =
        bytes.split_first_chunk::<4>().ok_or(CdrError::NoHeader(bytes.len()))?;
    let (msg, used) = match [header[0], header[1]] {
        [0x00, 0x01] => cdr_encoding::from_bytes::<M, LittleEndian>(payload)?,
        [0x00, 0x00] => cdr_encoding::from_bytes::<M, BigEndian>(payload)?,
        other => return Err(CdrError::UnsupportedEncapsulation(other)),
    };
    let left = payload.len().saturating_sub(used);
    if left > 3 {
        return Err(CdrError::TrailingBytes(left));
    }
    Ok(msg)
}
