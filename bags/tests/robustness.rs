//! Damaged input: truncation at every chunk boundary and inside records, corrupt chunks and
//! schemas, and arbitrary bytes. The reader must read everything before the damage, report
//! where it stopped, and never panic.
#![allow(clippy::expect_used, clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use common::*;
use densepcr_bags::read::{ReadOptions, read_all, scan_bytes};
use densepcr_bags::repair::{Severity, check};
use densepcr_bags::write::Compression;
use densepcr_bags::{Bag, BagWriter, WriterOptions};
use proptest::prelude::*;

fn sample(compression: Compression, frames: u64) -> Vec<u8> {
    let dir = scratch(&format!("sample-{}-{frames}", compression.as_str()));
    let path = dir.join("s.mcap");
    let mut w = BagWriter::create(
        &path,
        WriterOptions { compression, chunk_size: 4096, ..WriterOptions::default() },
    )
    .expect("create");
    write_sample(&mut w, frames, 100);
    w.finish().expect("finish");
    std::fs::read(&path).expect("read")
}

type Msg = (String, u64, u64, Vec<u8>);

fn messages(bytes: Vec<u8>) -> (Bag, Vec<Msg>) {
    let bag = Bag::from_bytes(bytes, ReadOptions::default()).expect("scan");
    let msgs = bag
        .messages(None)
        .map(|m| {
            let m = m.expect("every indexed message reads");
            (bag.topics[m.topic].name.clone(), m.log_time, m.publish_time, m.data)
        })
        .collect();
    (bag, msgs)
}

#[test]
fn truncation_at_every_chunk_boundary_and_inside_records() {
    for compression in [Compression::Zstd, Compression::None] {
        let full = sample(compression, 30);
        let (bag, all) = messages(full.clone());
        assert!(bag.complete());
        let chunks = bag.files[0].chunks.clone();
        assert!(chunks.len() >= 8, "want many chunks, got {}", chunks.len());
        let mut cuts = vec![0, 3, 8, 12];
        for c in &chunks {
            let end = c.offset + c.record_len;
            cuts.extend([
                c.offset,
                c.offset + 4,
                c.offset + 30,
                c.offset + c.record_len / 2,
                end - 1,
                end,
                end + 5,
            ]);
        }
        let len = full.len() as u64;
        cuts.extend((len.saturating_sub(400)..=len).step_by(7));
        cuts.push(len - 1);
        for cut in cuts {
            let cut = cut.min(len);
            let (bag, got) = messages(full[..cut as usize].to_vec());
            // Every message of each chunk that ends before the cut, and only messages that were written.
            let whole: u64 =
                chunks.iter().filter(|c| c.offset + c.record_len <= cut).map(|c| c.messages).sum();
            assert!(
                got.len() as u64 >= whole,
                "{compression:?} cut {cut}: {} < {whole}",
                got.len()
            );
            assert_eq!(
                got[..],
                all[..got.len()],
                "{compression:?} cut {cut}: not a prefix of what was written"
            );
            if cut < len {
                let stop =
                    bag.files[0].stop.as_ref().unwrap_or_else(|| panic!("cut {cut} not reported"));
                assert!(stop.offset <= cut);
            }
        }
    }
}

#[test]
fn a_cut_uncompressed_chunk_gives_its_complete_messages() {
    let full = sample(Compression::None, 30);
    let (bag, all) = messages(full.clone());
    let c = bag.files[0].chunks[3].clone();
    let before: u64 = bag.files[0].chunks[..3].iter().map(|c| c.messages).sum();
    let (bag, got) = messages(full[..(c.offset + c.record_len - 10) as usize].to_vec());
    assert!(got.len() as u64 > before, "nothing salvaged from the cut chunk");
    assert_eq!(got[..], all[..got.len()]);
    assert!(bag.files[0].chunks.last().expect("chunk").partial);
}

#[test]
fn a_corrupt_chunk_is_dropped_and_the_rest_is_read() {
    let mut bytes = sample(Compression::None, 30);
    let (bag, all) = messages(bytes.clone());
    let c = bag.files[0].chunks[4].clone();
    // Flip a byte inside the chunk's data: its CRC no longer matches.
    let at = (c.offset + c.record_len - 20) as usize;
    bytes[at] ^= 0xff;
    let (bag, got) = messages(bytes);
    assert_eq!(got.len() as u64, all.len() as u64 - c.messages);
    assert!(
        bag.files[0].problems.iter().any(|p| p.offset == c.offset),
        "{:?}",
        bag.files[0].problems
    );
    assert!(check(&bag).iter().any(|f| f.severity == Severity::Error));
}

/// A hand-made unchunked MCAP: header, the given schema record body, a channel on schema 1, one
/// message, data end, footer.
fn handmade(schema_body: &[u8]) -> Vec<u8> {
    fn record(out: &mut Vec<u8>, op: u8, body: &[u8]) {
        out.push(op);
        out.extend_from_slice(&(body.len() as u64).to_le_bytes());
        out.extend_from_slice(body);
    }
    fn string(out: &mut Vec<u8>, s: &str) {
        out.extend_from_slice(&(s.len() as u32).to_le_bytes());
        out.extend_from_slice(s.as_bytes());
    }
    let mut f = mcap::MAGIC.to_vec();
    let mut h = Vec::new();
    string(&mut h, "ros2");
    string(&mut h, "hand");
    record(&mut f, 0x01, &h);
    record(&mut f, 0x03, schema_body);
    let mut ch = Vec::new();
    ch.extend_from_slice(&1u16.to_le_bytes());
    ch.extend_from_slice(&1u16.to_le_bytes());
    string(&mut ch, "/camera/image_raw");
    string(&mut ch, "cdr");
    let mut meta = Vec::new();
    string(&mut meta, "offered_qos_profiles");
    string(&mut meta, &densepcr_bags::qos::to_yaml(&[densepcr_bags::qos::Qos::sensor_data()]));
    string(&mut meta, "topic_type_hash");
    string(&mut meta, densepcr_bags::Kind::Image.type_hash());
    ch.extend_from_slice(&(meta.len() as u32).to_le_bytes());
    ch.extend_from_slice(&meta);
    record(&mut f, 0x04, &ch);
    let mut m = Vec::new();
    m.extend_from_slice(&1u16.to_le_bytes());
    m.extend_from_slice(&0u32.to_le_bytes());
    m.extend_from_slice(&5u64.to_le_bytes());
    m.extend_from_slice(&5u64.to_le_bytes());
    m.extend_from_slice(&densepcr_msgs::cdr::encode(&image(0)).expect("cdr"));
    record(&mut f, 0x05, &m);
    record(&mut f, 0x0f, &0u32.to_le_bytes());
    let mut footer = Vec::new();
    footer.extend_from_slice(&[0u8; 20]);
    record(&mut f, 0x02, &footer);
    f.extend_from_slice(mcap::MAGIC);
    f
}

fn schema_body(id: u16, name: &str, encoding: &str, data: &[u8], claimed_len: u32) -> Vec<u8> {
    let mut b = Vec::new();
    b.extend_from_slice(&id.to_le_bytes());
    b.extend_from_slice(&(name.len() as u32).to_le_bytes());
    b.extend_from_slice(name.as_bytes());
    b.extend_from_slice(&(encoding.len() as u32).to_le_bytes());
    b.extend_from_slice(encoding.as_bytes());
    b.extend_from_slice(&claimed_len.to_le_bytes());
    b.extend_from_slice(data);
    b
}

#[test]
fn corrupt_schemas_are_reported_not_fatal() {
    let good_text = densepcr_msgs::schema::schema_text::<densepcr_msgs::sensor_msgs::Image>();
    // Sanity: the hand-made file with a good schema reads and decodes.
    let good = handmade(&schema_body(
        1,
        "sensor_msgs/msg/Image",
        "ros2msg",
        good_text.as_bytes(),
        good_text.len() as u32,
    ));
    assert_eq!(read_all(&good).expect("good").decoded, 1);
    let bag = Bag::from_bytes(good, ReadOptions::default()).expect("bag");
    assert!(check(&bag).iter().all(|f| f.severity != Severity::Error), "{:#?}", check(&bag));

    // Schema data length past the record: the schema is skipped, the topic has no type.
    let bad_len =
        handmade(&schema_body(1, "sensor_msgs/msg/Image", "ros2msg", b"uint8 x", 1 << 30));
    let bag = Bag::from_bytes(bad_len.clone(), ReadOptions::default()).expect("bag");
    assert!(!bag.files[0].problems.is_empty());
    assert_eq!(bag.skipped_topics().len(), 1);
    assert_eq!(read_all(&bad_len).expect("read").messages, 1);
    // Schema id 0, a non-UTF-8 text, a foreign encoding, a truncated header: all reported.
    for body in [
        schema_body(0, "sensor_msgs/msg/Image", "ros2msg", b"x", 1),
        schema_body(1, "sensor_msgs/msg/Image", "ros2msg", &[0xff, 0xfe], 2),
        schema_body(1, "sensor_msgs/msg/Image", "jsonschema", b"{}", 2),
        vec![1, 0, 200],
    ] {
        let bytes = handmade(&body);
        let bag = Bag::from_bytes(bytes.clone(), ReadOptions::default()).expect("bag");
        let findings = check(&bag);
        assert!(findings.iter().any(|f| f.severity == Severity::Error), "{findings:#?}");
        read_all(&bytes).expect("never fails on framing-intact input");
    }
}

#[test]
fn not_mcap_is_a_typed_error() {
    assert!(matches!(
        read_all(b"hello world, not a bag"),
        Err(densepcr_bags::ReadError::NotMcap(_))
    ));
    let empty = scan_bytes("e", b"", &ReadOptions::default()).expect("empty is a cut file");
    assert!(empty.stop.is_some());
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_bytes_never_panic(mut bytes in proptest::collection::vec(any::<u8>(), 0..2048), magic in any::<bool>()) {
        if magic {
            bytes.splice(0..0, mcap::MAGIC.iter().copied());
        }
        let _ = read_all(&bytes);
    }

    #[test]
    fn mutated_bags_never_panic(flips in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
                                cut in any::<prop::sample::Index>(), lz4 in any::<bool>()) {
        thread_local!(static BAGS: (Vec<u8>, Vec<u8>) = (sample(Compression::Zstd, 3), sample(Compression::Lz4, 3)));
        let mut bytes = BAGS.with(|b| if lz4 { b.1.clone() } else { b.0.clone() });
        for (i, v) in flips {
            let i = i.index(bytes.len());
            bytes[i] ^= v | 1;
        }
        let keep = cut.index(bytes.len() + 1).max(bytes.len() / 2);
        bytes.truncate(keep);
        if let Ok(bag) = Bag::from_bytes(bytes.clone(), ReadOptions::default()) {
            let _ = check(&bag);
        }
        let _ = read_all(&bytes);
    }
}
