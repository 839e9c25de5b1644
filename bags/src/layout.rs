//! Length prefixes of MCAP records, checked against the record before the `mcap` crate parses
//! it. mcap 0.26 (through binrw) allocates what a string, byte array or map claims before
//! reading it, so a 100-byte file claiming a 4 GB schema name made the reader allocate 4 GB
//! (found by the `bag_read` and `bag_recover` fuzz targets; fuzz/regressions/). This walks each
//! record by the layouts of the MCAP specification (https://mcap.dev/spec) and refuses one
//! whose prefixes reach past its end. Written by hand because no crate checks this; it
//! validates only, the `mcap` crate still does the parsing.

use mcap::records::op;

/// A read position in one record body.
struct Cursor<'a> {
    rest: &'a [u8],
}

impl<'a> Cursor<'a> {
    fn take(&mut self, n: u64) -> Option<&'a [u8]> {
        let n = usize::try_from(n).ok()?;
        if n > self.rest.len() {
            return None;
        }
        let (head, tail) = self.rest.split_at(n);
        self.rest = tail;
        Some(head)
    }

    fn skip(&mut self, n: u64) -> Option<()> {
        self.take(n).map(|_| ())
    }

    fn u32(&mut self) -> Option<u32> {
        let b = self.take(4)?;
        Some(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn u64(&mut self) -> Option<u64> {
        let b = self.take(8)?;
        let mut a = [0; 8];
        a.copy_from_slice(b);
        Some(u64::from_le_bytes(a))
    }

    /// `uint32` byte length + bytes (strings, `Schema.data`).
    fn bytes32(&mut self) -> Option<()> {
        let n = self.u32()?;
        self.skip(u64::from(n))
    }

    /// `uint64` byte length + bytes (`Chunk.records`, `Attachment.data`).
    fn bytes64(&mut self) -> Option<()> {
        let n = self.u64()?;
        self.skip(n)
    }

    /// `uint32` byte length + `(string, string)` pairs, each string within the map.
    fn string_map(&mut self) -> Option<()> {
        let n = self.u32()?;
        let mut inner = Cursor { rest: self.take(u64::from(n))? };
        while !inner.rest.is_empty() {
            inner.bytes32()?;
            inner.bytes32()?;
        }
        Some(())
    }
}

/// Whether every length prefix of the record `opcode` with `body` fits inside the body.
/// Unknown opcodes pass (the reader skips them).
pub fn lengths_fit(opcode: u8, body: &[u8]) -> bool {
    let mut c = Cursor { rest: body };
    let ok = match opcode {
        op::HEADER => c.bytes32().and_then(|_| c.bytes32()),
        op::SCHEMA => c.skip(2).and_then(|_| c.bytes32()).and_then(|_| c.bytes32()).and_then(|_| c.bytes32()),
        op::CHANNEL => c.skip(4).and_then(|_| c.bytes32()).and_then(|_| c.bytes32()).and_then(|_| c.string_map()),
        op::CHUNK => c.skip(28).and_then(|_| c.bytes32()).and_then(|_| c.bytes64()),
        op::MESSAGE_INDEX => c.skip(2).and_then(|_| c.bytes32()),
        op::CHUNK_INDEX => c.skip(32).and_then(|_| c.bytes32()).and_then(|_| c.skip(8)).and_then(|_| c.bytes32()),
        op::ATTACHMENT => c.skip(16).and_then(|_| c.bytes32()).and_then(|_| c.bytes32()).and_then(|_| c.bytes64()),
        op::ATTACHMENT_INDEX => c.skip(40).and_then(|_| c.bytes32()).and_then(|_| c.bytes32()),
        op::STATISTICS => c.skip(42).and_then(|_| c.bytes32()),
        op::METADATA => c.bytes32().and_then(|_| c.string_map()),
        op::METADATA_INDEX => c.skip(16).and_then(|_| c.bytes32()),
        _ => Some(()),
    };
    ok.is_some()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn string(s: &str) -> Vec<u8> {
        let mut v = (s.len() as u32).to_le_bytes().to_vec();
        v.extend_from_slice(s.as_bytes());
        v
    }

    #[test]
    fn real_records_fit_and_claims_past_the_end_do_not() {
        let mut schema = 7u16.to_le_bytes().to_vec();
        schema.extend(string("sensor_msgs/msg/Image"));
        schema.extend(string("ros2msg"));
        schema.extend(string("uint32 height"));
        assert!(lengths_fit(op::SCHEMA, &schema));
        // The schema name claims 4 GB.
        let mut bad = 7u16.to_le_bytes().to_vec();
        bad.extend(0xffff_fff0u32.to_le_bytes());
        bad.extend(b"abc");
        assert!(!lengths_fit(op::SCHEMA, &bad));
        assert!(!lengths_fit(op::SCHEMA, &schema[..schema.len() - 1]), "data cut short");

        let mut meta = string("rosbag2");
        let mut map = string("k");
        map.extend(string("v"));
        meta.extend((map.len() as u32).to_le_bytes());
        meta.extend(&map);
        assert!(lengths_fit(op::METADATA, &meta));
        // A pair whose value claims more than the map holds.
        let mut bad = string("rosbag2");
        let mut map = string("k");
        map.extend(1000u32.to_le_bytes());
        bad.extend((map.len() as u32).to_le_bytes());
        bad.extend(&map);
        assert!(!lengths_fit(op::METADATA, &bad));
        assert!(lengths_fit(0x80, b"anything"), "unknown opcodes are skipped, not refused");
    }
}
