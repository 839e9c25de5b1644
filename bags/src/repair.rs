//! `recover` (the `ros2 bag reindex` role: any readable part of a damaged bag into a valid one)
//! and `check` (a bag against the rosbag2 MCAP profile).

use std::path::Path;

use crate::metadata::BagMetadata;
use crate::read::{Bag, ReadError, Stop};
use crate::types::Payload;
use crate::write::{BagWriter, WriteError, WriterOptions};

#[derive(Debug, thiserror::Error)]
pub enum RepairError {
    #[error(transparent)]
    Read(#[from] ReadError),
    #[error(transparent)]
    Write(#[from] WriteError),
}

/// What [`recover`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct RecoverReport {
    /// Messages written to the output.
    pub saved: u64,
    /// Messages the input says it held but that could not be read, when the input says how
    /// many it held (its statistics or its rosbag2 metadata); `None` when nothing says so
    /// (a recorder killed before closing its file).
    pub lost: Option<u64>,
    /// Messages taken from a chunk that the end of the file cut.
    pub from_cut_chunks: u64,
    /// Messages whose channel was never defined (dropped).
    pub orphans: u64,
    /// Where each damaged file stopped.
    pub stops: Vec<Stop>,
    /// Bytes of the input after the last record read.
    pub unread_tail_bytes: u64,
    pub problems: Vec<String>,
}

/// How many messages the bag said it held, from its own records.
fn expected_messages(bag: &Bag) -> Option<u64> {
    let mut total = 0;
    for f in &bag.files {
        let n = match &f.statistics {
            Some(s) => s.message_count,
            None => f
                .metadata
                .iter()
                .filter(|m| m.name == "rosbag2")
                .find_map(|m| m.metadata.get("serialized_metadata"))
                .and_then(|s| BagMetadata::parse(s).ok())
                .map(|m| m.message_count)?,
        };
        total += n;
    }
    Some(total)
}

/// Rewrites every readable message of `input` (a file or a bag directory), in log-time order,
/// into a new valid bag at `output` with its topics, schemas and QoS as they were.
pub fn recover(
    input: &Path,
    output: &Path,
    options: WriterOptions,
) -> Result<RecoverReport, RepairError> {
    recover_bag(&Bag::open(input)?, output, options)
}

/// As [`recover`], from a bag already scanned (e.g. by [`Bag::from_bytes`]).
pub fn recover_bag(
    bag: &Bag,
    output: &Path,
    options: WriterOptions,
) -> Result<RecoverReport, RepairError> {
    let mut w = BagWriter::create(output, options)?;
    let mut ids = Vec::with_capacity(bag.topics.len());
    for t in &bag.topics {
        ids.push(w.add_topic_raw(
            &t.name,
            &t.type_name,
            &t.schema_encoding,
            &t.schema,
            &t.qos_yaml,
            &t.type_hash,
        )?);
    }
    let mut saved = 0;
    let mut problems = Vec::new();
    for m in bag.messages(None) {
        match m {
            Ok(m) => {
                w.write_raw(ids[m.topic], &m.data, m.log_time, m.publish_time)?;
                saved += 1;
            }
            Err(e) => problems.push(e.to_string()),
        }
    }
    w.finish()?;
    let from_cut_chunks =
        bag.files.iter().flat_map(|f| &f.chunks).filter(|c| c.partial).map(|c| c.messages).sum();
    let orphans = bag.files.iter().map(|f| f.orphans).sum();
    let stops: Vec<Stop> = bag.files.iter().filter_map(|f| f.stop.clone()).collect();
    let unread_tail_bytes = bag
        .files
        .iter()
        .filter_map(|f| f.stop.as_ref().map(|s| f.len.saturating_sub(s.offset)))
        .sum();
    for f in &bag.files {
        problems.extend(f.problems.iter().map(|p| format!("{} @{}: {}", f.name, p.offset, p.what)));
    }
    Ok(RecoverReport {
        saved,
        lost: expected_messages(bag).map(|n| n.saturating_sub(saved)),
        from_cut_chunks,
        orphans,
        stops,
        unread_tail_bytes,
        problems,
    })
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Severity {
    Warning,
    Error,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Finding {
    pub severity: Severity,
    pub what: String,
}

fn err(v: &mut Vec<Finding>, what: String) {
    v.push(Finding { severity: Severity::Error, what });
}
fn warn(v: &mut Vec<Finding>, what: String) {
    v.push(Finding { severity: Severity::Warning, what });
}

/// Validates a bag against the rosbag2 MCAP profile (`foxglove/mcap` registry and
/// `rosbag2_storage_mcap`) and reads every message; errors make `ros2 bag play` fail or lose
/// data, warnings are departures from what rosbag2 itself writes.
pub fn check(bag: &Bag) -> Vec<Finding> {
    let mut out = Vec::new();
    for f in &bag.files {
        let n = &f.name;
        match f.profile.as_deref() {
            Some("ros2") => {}
            Some(p) => err(
                &mut out,
                format!("{n}: header profile is {p:?}, the ros2 profile requires \"ros2\""),
            ),
            None => err(&mut out, format!("{n}: no header record")),
        }
        if let Some(s) = &f.stop {
            err(
                &mut out,
                format!(
                    "{n}: damaged: reading stopped at byte {} of {}: {} (run `densepcr bag recover`)",
                    s.offset, f.len, s.reason
                ),
            );
        }
        for p in &f.problems {
            err(&mut out, format!("{n} @{}: {}", p.offset, p.what));
        }
        if f.orphans > 0 {
            err(&mut out, format!("{n}: {} messages on undefined channels", f.orphans));
        }
        if f.complete() && !f.data_end {
            err(&mut out, format!("{n}: no data end record"));
        }
        match &f.statistics {
            None => warn(
                &mut out,
                format!("{n}: no statistics in the summary (readers must scan the whole file)"),
            ),
            Some(s) => {
                if s.message_count != f.message_count() {
                    err(
                        &mut out,
                        format!(
                            "{n}: statistics say {} messages, the file holds {}",
                            s.message_count,
                            f.message_count()
                        ),
                    );
                }
                if s.chunk_count as usize != f.chunks.len() {
                    err(
                        &mut out,
                        format!(
                            "{n}: statistics say {} chunks, the file holds {}",
                            s.chunk_count,
                            f.chunks.len()
                        ),
                    );
                }
            }
        }
        if f.complete() && f.chunk_indexes.len() != f.chunks.len() {
            warn(
                &mut out,
                format!(
                    "{n}: {} chunk indexes for {} chunks (no fast seeking)",
                    f.chunk_indexes.len(),
                    f.chunks.len()
                ),
            );
        }
        if !f.metadata.iter().any(|m| m.name == "rosbag2") {
            warn(
                &mut out,
                format!(
                    "{n}: no `rosbag2` metadata record (rosbag2 rebuilds its metadata from the summary)"
                ),
            );
        }
        for (id, s) in &f.schemas {
            if !matches!(s.encoding.as_str(), "ros2msg" | "ros2idl") {
                err(
                    &mut out,
                    format!(
                        "{n}: schema {id} {:?} has encoding {:?}, the ros2 profile requires ros2msg or ros2idl",
                        s.name, s.encoding
                    ),
                );
            }
            if s.data.is_empty() {
                err(&mut out, format!("{n}: schema {id} {:?} is empty", s.name));
            } else if std::str::from_utf8(&s.data).is_err() {
                err(&mut out, format!("{n}: schema {id} {:?} is not UTF-8 text", s.name));
            }
            if !s.name.contains('/') {
                err(
                    &mut out,
                    format!(
                        "{n}: schema {id} name {:?} is not a ROS type name (pkg/msg/Type)",
                        s.name
                    ),
                );
            }
        }
        for ch in f.channels.values() {
            let t = &ch.topic;
            if ch.message_encoding != "cdr" {
                err(
                    &mut out,
                    format!(
                        "{n}: channel {t:?} message encoding is {:?}, the ros2 profile requires cdr",
                        ch.message_encoding
                    ),
                );
            }
            if ch.schema_id == 0 {
                err(&mut out, format!("{n}: channel {t:?} has no schema"));
            }
            match ch.metadata.get("offered_qos_profiles") {
                None => err(
                    &mut out,
                    format!("{n}: channel {t:?} lacks the required offered_qos_profiles metadata"),
                ),
                Some(y) => {
                    if let Err(e) = crate::qos::parse(y) {
                        err(&mut out, format!("{n}: channel {t:?}: {e}"));
                    }
                }
            }
            if !ch.metadata.contains_key("topic_type_hash") {
                warn(
                    &mut out,
                    format!(
                        "{n}: channel {t:?} has no topic_type_hash (rosbag2 since Jazzy writes one)"
                    ),
                );
            }
            if !t.starts_with('/') {
                warn(&mut out, format!("{n}: topic {t:?} is not an absolute name"));
            }
        }
    }
    // Every message: the CDR encapsulation header, and a full decode for our types.
    let mut bad: Vec<(usize, u64, String)> = vec![(0, 0, String::new()); bag.topics.len()];
    let mut unreadable = 0u64;
    for m in bag.messages(None) {
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                unreadable += 1;
                if unreadable == 1 {
                    err(&mut out, format!("message unreadable: {e}"));
                }
                continue;
            }
        };
        let t = &bag.topics[m.topic];
        let header_ok = m.data.len() >= 4 && m.data[0] == 0 && m.data[1] <= 1;
        let problem = if !header_ok {
            Some("no CDR encapsulation header".to_owned())
        } else if let Some(kind) = t.kind {
            Payload::decode(kind, &m.data, usize::MAX).err().map(|e| e.to_string())
        } else {
            None
        };
        if let Some(p) = problem {
            let b = &mut bad[m.topic];
            b.0 += 1;
            if b.0 == 1 {
                b.1 = m.log_time;
                b.2 = p;
            }
        }
    }
    if unreadable > 1 {
        err(&mut out, format!("{unreadable} messages unreadable"));
    }
    for (t, (count, at, first)) in bag.topics.iter().zip(bad) {
        if count > 0 {
            err(
                &mut out,
                format!(
                    "topic {:?} ({}): {count} of {} messages do not decode; first at log time {at}: {first}",
                    t.name, t.type_name, t.count
                ),
            );
        }
    }
    for t in bag.skipped_topics() {
        warn(
            &mut out,
            format!(
                "topic {:?} of type {:?} is not one densepcr decodes (kept, not checked beyond CDR framing)",
                t.name, t.type_name
            ),
        );
    }
    out
}
