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

    /// `uint32` byte length + entries of `size` bytes each (`Map<uint16, uint64>`, the
    /// `MessageIndex` entries). The length must hold whole entries: mcap 0.26 reads entries
    /// while it is short of the length, so a ragged one makes it read past the map and take the
    /// next field from the wrong place — a `ChunkIndex` whose map claimed 5 bytes made it read
    /// `compression`'s length from the fields after the map and allocate 2.2 GB
    /// (`bag_recover`, 2026-12-20).
    fn entries32(&mut self, size: u64) -> Option<()> {
        let n = u64::from(self.u32()?);
        if !n.is_multiple_of(size) {
            return None;
        }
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

/// `Map<uint16, uint64>` entry: channel id + offset or count.
const ID_OFFSET_ENTRY: u64 = 2 + 8;
/// `MessageIndex` entry: log time + offset.
const MESSAGE_INDEX_ENTRY: u64 = 8 + 8;

/// Whether every length prefix of the record `opcode` with `body` fits inside the body.
/// Unknown opcodes pass (the reader skips them).
pub fn lengths_fit(opcode: u8, body: &[u8]) -> bool {
    let mut c = Cursor { rest: body };
    let ok = match opcode {
        op::HEADER => c.bytes32().and_then(|_| c.bytes32()),
        op::SCHEMA => {
            c.skip(2).and_then(|_| c.bytes32()).and_then(|_| c.bytes32()).and_then(|_| c.bytes32())
        }
        op::CHANNEL => c
            .skip(4)
            .and_then(|_| c.bytes32())
            .and_then(|_| c.bytes32())
            .and_then(|_| c.string_map()),
        op::CHUNK => c.skip(28).and_then(|_| c.bytes32()).and_then(|_| c.bytes64()),
        op::MESSAGE_INDEX => c.skip(2).and_then(|_| c.entries32(MESSAGE_INDEX_ENTRY)),
        op::CHUNK_INDEX => c
            .skip(32)
            .and_then(|_| c.entries32(ID_OFFSET_ENTRY))
            .and_then(|_| c.skip(8))
            .and_then(|_| c.bytes32()),
        op::ATTACHMENT => {
            c.skip(16).and_then(|_| c.bytes32()).and_then(|_| c.bytes32()).and_then(|_| c.bytes64())
        }
        op::ATTACHMENT_INDEX => c.skip(40).and_then(|_| c.bytes32()).and_then(|_| c.bytes32()),
        op::STATISTICS => c.skip(42).and_then(|_| c.entries32(ID_OFFSET_ENTRY)),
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

    /// `ChunkIndex` by the spec: four `uint64`, the `Map<uint16, uint64>` given as its bytes,
    /// `message_index_length`, `compression`, two sizes.
    fn chunk_index(map_len: u32, map: &[u8]) -> Vec<u8> {
        let mut v = Vec::new();
        for x in [1u64, 2, 43, 1470] {
            v.extend(x.to_le_bytes());
        }
        v.extend(map_len.to_le_bytes());
        v.extend(map);
        v.extend(26u64.to_le_bytes());
        v.extend(string("zstd"));
        v.extend(1421u64.to_le_bytes());
        v.extend(5601u64.to_le_bytes());
        v
    }

    #[test]
    fn maps_and_vectors_of_fixed_entries_hold_whole_entries() {
        let mut entry = 7u16.to_le_bytes().to_vec();
        entry.extend(1513u64.to_le_bytes());
        let good = chunk_index(10, &entry);
        assert!(lengths_fit(op::CHUNK_INDEX, &good));
        // The layout is the one mcap itself reads.
        match mcap::read::parse_record(op::CHUNK_INDEX, &good) {
            Ok(mcap::records::Record::ChunkIndex(ci)) => {
                assert_eq!(ci.message_index_offsets.into_iter().collect::<Vec<_>>(), [(7, 1513)]);
                assert_eq!(
                    (ci.message_index_length, ci.compression.as_str(), ci.uncompressed_size),
                    (26, "zstd", 5601)
                );
            }
            other => panic!("mcap read {other:?}"),
        }
        assert!(lengths_fit(op::CHUNK_INDEX, &chunk_index(0, &[])), "an empty map");
        // The fuzz find's shape: a map claiming half an entry. mcap reads a whole entry, then
        // `message_index_length` and `compression` from bytes 5 further on, where this body's
        // "std" and the next byte make a 2.4 GB string length (so mcap is not run on it here).
        assert!(!lengths_fit(op::CHUNK_INDEX, &chunk_index(5, &entry[..5])));
        assert!(!lengths_fit(
            op::CHUNK_INDEX,
            &chunk_index(15, &[entry.clone(), entry[..5].to_vec()].concat())
        ));

        let mut index = 3u16.to_le_bytes().to_vec();
        index.extend(32u32.to_le_bytes());
        for x in [10u64, 100, 20, 200] {
            index.extend(x.to_le_bytes());
        }
        assert!(lengths_fit(op::MESSAGE_INDEX, &index));
        match mcap::read::parse_record(op::MESSAGE_INDEX, &index) {
            Ok(mcap::records::Record::MessageIndex(mi)) => assert_eq!(mi.records.len(), 2),
            other => panic!("mcap read {other:?}"),
        }
        index[2..6].copy_from_slice(&24u32.to_le_bytes());
        assert!(!lengths_fit(op::MESSAGE_INDEX, &index), "one and a half entries");

        let mut stats = vec![0u8; 42];
        stats.extend(10u32.to_le_bytes());
        stats.extend(&entry);
        assert!(lengths_fit(op::STATISTICS, &stats));
        stats[42..46].copy_from_slice(&4u32.to_le_bytes());
        assert!(!lengths_fit(op::STATISTICS, &stats[..50]), "a count map of 4 bytes");
    }
}
