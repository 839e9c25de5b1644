//! Reading bags written by anyone: a single `.mcap` or a rosbag2 directory.
//!
//! The reader walks the file record by record itself (the framing is an opcode and a length),
//! so it knows exactly where a damaged or cut file stops: everything before that point is read,
//! a record whose framing is intact but whose content is bad is skipped and reported, and a
//! chunk cut short still gives the messages that were complete in it. Record contents are
//! parsed by the `mcap` crate. Nothing here panics on bad input; [`read_all`] is the fuzzable
//! entry point.
//!
//! Messages come out in log-time order (stable: ties keep file order), across the files of a
//! bag directory too. Scanning keeps one small index entry per message and re-reads a chunk
//! when its messages are wanted, so memory does not grow with the bag.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufReader, Cursor, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use mcap::records::{self, op};

use crate::metadata::{BagMetadata, MetadataError};
use crate::qos::{self, Qos, QosError};
use crate::types::{Kind, Payload};

#[derive(Debug, Clone)]
pub struct ReadOptions {
    /// Largest record (and decompressed chunk) accepted, in bytes.
    pub max_record_bytes: u64,
    /// Largest message decoded into a typed value.
    pub max_message_bytes: usize,
}

impl Default for ReadOptions {
    fn default() -> Self {
        Self {
            max_record_bytes: 1 << 30,
            max_message_bytes: densepcr_msgs::cdr::DEFAULT_MAX_MESSAGE_BYTES,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{0} is not an MCAP file (bad magic)")]
    NotMcap(String),
    #[error("{path}: {source}")]
    Metadata { path: PathBuf, source: MetadataError },
    #[error("{0} holds no .mcap file (no metadata.yaml naming one, none in the directory)")]
    NoFiles(PathBuf),
    #[error("message at offset {offset} of {file}: {reason}")]
    Message { file: String, offset: u64, reason: String },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ReadError + '_ {
    move |source| ReadError::Io { path: path.to_owned(), source }
}

/// Why reading a file stopped before its footer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Stop {
    /// Byte offset of the first record that could not be read.
    pub offset: u64,
    pub reason: String,
}

/// Something wrong that did not stop the reading.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Problem {
    pub offset: u64,
    pub what: String,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SchemaInfo {
    pub name: String,
    pub encoding: String,
    pub data: Vec<u8>,
}

/// A chunk as found in the file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChunkInfo {
    /// Offset of the chunk record.
    pub offset: u64,
    /// Length of the whole record, opcode and length included.
    pub record_len: u64,
    pub compression: String,
    pub compressed_size: u64,
    pub uncompressed_size: u64,
    pub messages: u64,
    /// Cut short by the end of the file; its messages are those complete in the part that is there.
    pub partial: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Loc {
    /// Message data at this file offset.
    Loose { offset: u64, len: u64 },
    /// The `ordinal`-th message record of chunk `chunk`.
    Chunk { chunk: u32, ordinal: u32 },
}

#[derive(Debug, Clone, Copy)]
struct MsgRef {
    channel: u16,
    sequence: u32,
    log_time: u64,
    publish_time: u64,
    loc: Loc,
}

/// What one scan of one MCAP file found.
#[derive(Debug, Clone, Default)]
pub struct FileScan {
    pub name: String,
    pub len: u64,
    pub profile: Option<String>,
    pub library: Option<String>,
    pub schemas: BTreeMap<u16, SchemaInfo>,
    pub channels: BTreeMap<u16, records::Channel>,
    pub chunks: Vec<ChunkInfo>,
    pub metadata: Vec<records::Metadata>,
    pub statistics: Option<records::Statistics>,
    pub chunk_indexes: Vec<records::ChunkIndex>,
    pub attachments: u64,
    pub data_end: bool,
    pub footer: Option<records::Footer>,
    /// `None` when the file was read to its end magic.
    pub stop: Option<Stop>,
    pub problems: Vec<Problem>,
    /// Messages whose channel was never defined.
    pub orphans: u64,
    messages: Vec<MsgRef>,
}

impl FileScan {
    pub fn message_count(&self) -> u64 {
        self.messages.len() as u64
    }
    pub fn complete(&self) -> bool {
        self.stop.is_none()
    }
}

const RECORD_PREFIX: u64 = 9;
/// channel id, sequence, log time, publish time.
const MESSAGE_HEADER: usize = 2 + 4 + 8 + 8;

/// `mcap::read::parse_record`, after checking that the record's length prefixes fit in it
/// ([`crate::layout`]): the crate allocates what they claim before reading.
fn parse_record(opcode: u8, body: &[u8]) -> mcap::McapResult<records::Record<'_>> {
    if !crate::layout::lengths_fit(opcode, body) {
        return Err(mcap::McapError::UnexpectedEof);
    }
    mcap::read::parse_record(opcode, body)
}

fn parse_message_header(body: &[u8]) -> Option<records::MessageHeader> {
    let h = body.get(..MESSAGE_HEADER)?;
    let u64_at = |i: usize| h.get(i..i + 8).and_then(|b| b.try_into().ok()).map(u64::from_le_bytes);
    Some(records::MessageHeader {
        channel_id: u16::from_le_bytes([h[0], h[1]]),
        sequence: u32::from_le_bytes([h[2], h[3], h[4], h[5]]),
        log_time: u64_at(6)?,
        publish_time: u64_at(14)?,
    })
}

struct Scanner<'o> {
    options: &'o ReadOptions,
    scan: FileScan,
}

impl Scanner<'_> {
    fn problem(&mut self, offset: u64, what: impl Into<String>) {
        self.scan.problems.push(Problem { offset, what: what.into() });
    }

    fn add_schema(&mut self, offset: u64, header: records::SchemaHeader, data: &[u8]) {
        if header.id == 0 {
            self.problem(offset, format!("schema {:?} has the invalid id 0", header.name));
            return;
        }
        let info = SchemaInfo { name: header.name, encoding: header.encoding, data: data.to_vec() };
        match self.scan.schemas.get(&header.id) {
            Some(old) if *old != info => {
                self.problem(
                    offset,
                    format!(
                        "schema {} redefined differently ({:?} vs {:?})",
                        header.id, old.name, info.name
                    ),
                );
            }
            Some(_) => {}
            None => {
                self.scan.schemas.insert(header.id, info);
            }
        }
    }

    fn add_channel(&mut self, offset: u64, ch: records::Channel) {
        match self.scan.channels.get(&ch.id) {
            Some(old) if *old != ch => {
                self.problem(
                    offset,
                    format!(
                        "channel {} redefined differently ({:?} vs {:?})",
                        ch.id, old.topic, ch.topic
                    ),
                );
            }
            Some(_) => {}
            None => {
                if ch.schema_id != 0 && !self.scan.schemas.contains_key(&ch.schema_id) {
                    self.problem(
                        offset,
                        format!(
                            "channel {:?} refers to schema {} before it is defined",
                            ch.topic, ch.schema_id
                        ),
                    );
                }
                self.scan.channels.insert(ch.id, ch);
            }
        }
    }

    fn add_message(&mut self, header: records::MessageHeader, loc: Loc) {
        self.scan.messages.push(MsgRef {
            channel: header.channel_id,
            sequence: header.sequence,
            log_time: header.log_time,
            publish_time: header.publish_time,
            loc,
        });
    }

    /// Reads the records of a chunk; `cut` when only `data` of it is in the file.
    fn chunk(
        &mut self,
        offset: u64,
        record_len: u64,
        mut header: records::ChunkHeader,
        data: &[u8],
        cut: bool,
    ) {
        let chunk_no = self.scan.chunks.len() as u32;
        let mut info = ChunkInfo {
            offset,
            record_len,
            compression: header.compression.clone(),
            compressed_size: header.compressed_size,
            uncompressed_size: header.uncompressed_size,
            messages: 0,
            partial: cut,
        };
        if header.uncompressed_size > self.options.max_record_bytes {
            self.problem(
                offset,
                format!(
                    "chunk claims {} bytes uncompressed, over the limit; skipped",
                    header.uncompressed_size
                ),
            );
            self.scan.chunks.push(info);
            return;
        }
        if cut {
            header.compressed_size = data.len() as u64;
            // The CRC covers the whole chunk; what is left of it cannot be checked.
            header.uncompressed_crc = 0;
        }
        // Commit a chunk's records only once all are read: a bad CRC shows only at its end.
        let mut schemas = Vec::new();
        let mut channels = Vec::new();
        let mut messages = Vec::new();
        let failure =
            chunk_records(&header, data, self.options.max_record_bytes, |opcode, body| {
                match parse_record(opcode, body) {
                    Ok(records::Record::Schema { header, data }) => {
                        schemas.push((header, data.into_owned()))
                    }
                    Ok(records::Record::Channel(ch)) => channels.push(ch),
                    Ok(records::Record::Message { header, .. }) => messages.push(header),
                    Ok(_) => {}
                    Err(e) => return Err(e),
                }
                Ok(())
            })
            .err();
        let keep = match failure {
            None => true,
            // A cut chunk ends in the middle of something by definition.
            Some(_) if cut => true,
            Some(e) => {
                self.problem(
                    offset,
                    format!("chunk of {} messages or more dropped: {e}", messages.len()),
                );
                false
            }
        };
        if keep {
            for (h, d) in schemas {
                self.add_schema(offset, h, &d);
            }
            for ch in channels {
                self.add_channel(offset, ch);
            }
            info.messages = messages.len() as u64;
            for (ordinal, h) in messages.into_iter().enumerate() {
                self.add_message(h, Loc::Chunk { chunk: chunk_no, ordinal: ordinal as u32 });
            }
        }
        self.scan.chunks.push(info);
    }

    fn run<R: Read + Seek>(&mut self, r: &mut R, len: u64) -> Result<(), ReadError> {
        self.scan.len = len;
        let mut magic = [0u8; 8];
        let have = read_up_to(r, &mut magic)
            .map_err(|e| ReadError::Io { path: self.scan.name.clone().into(), source: e })?;
        if magic[..have] != mcap::MAGIC[..have] {
            return Err(ReadError::NotMcap(self.scan.name.clone()));
        }
        if have < 8 {
            self.scan.stop =
                Some(Stop { offset: 0, reason: "file ends inside the MCAP magic".into() });
            return Ok(());
        }
        let mut pos = 8u64;
        let mut in_summary = false;
        loop {
            let left = len - pos;
            if left == 0 {
                self.scan.stop = Some(Stop {
                    offset: pos,
                    reason: "file ends without a footer (not closed)".into(),
                });
                return Ok(());
            }
            if left < RECORD_PREFIX {
                self.scan.stop = Some(Stop {
                    offset: pos,
                    reason: format!("file ends inside a record header ({left} bytes left)"),
                });
                return Ok(());
            }
            let mut prefix = [0u8; 9];
            r.read_exact(&mut prefix).map_err(io(Path::new(&self.scan.name)))?;
            let opcode = prefix[0];
            let body_len = u64::from_le_bytes([
                prefix[1], prefix[2], prefix[3], prefix[4], prefix[5], prefix[6], prefix[7],
                prefix[8],
            ]);
            let available = left - RECORD_PREFIX;
            if body_len > available {
                if opcode == op::CHUNK && available <= self.options.max_record_bytes {
                    // A chunk cut by the end of the file: salvage what is complete in it.
                    let body = read_body(r, available, &self.scan.name)?;
                    if let Some((header, data)) = chunk_parts(&body) {
                        self.chunk(pos, RECORD_PREFIX.saturating_add(body_len), header, data, true);
                    }
                }
                self.scan.stop = Some(Stop {
                    offset: pos,
                    reason: format!(
                        "record 0x{opcode:02x} of {body_len} bytes is cut by the end of the file ({available} bytes left)"
                    ),
                });
                return Ok(());
            }
            if body_len > self.options.max_record_bytes {
                self.scan.stop = Some(Stop {
                    offset: pos,
                    reason: format!("record 0x{opcode:02x} of {body_len} bytes is over the limit"),
                });
                return Ok(());
            }
            let at = pos;
            pos += RECORD_PREFIX + body_len;
            match opcode {
                // Large records we do not need are skipped without reading them.
                op::ATTACHMENT => {
                    self.scan.attachments += 1;
                    r.seek(SeekFrom::Start(pos)).map_err(io(Path::new(&self.scan.name)))?;
                    continue;
                }
                op::MESSAGE => {
                    let mut h = [0u8; MESSAGE_HEADER];
                    if body_len < MESSAGE_HEADER as u64 {
                        self.problem(at, "message record shorter than its header");
                    } else {
                        r.read_exact(&mut h).map_err(io(Path::new(&self.scan.name)))?;
                        if let Some(header) = parse_message_header(&h) {
                            let offset = at + RECORD_PREFIX + MESSAGE_HEADER as u64;
                            self.add_message(
                                header,
                                Loc::Loose { offset, len: body_len - MESSAGE_HEADER as u64 },
                            );
                        }
                    }
                    r.seek(SeekFrom::Start(pos)).map_err(io(Path::new(&self.scan.name)))?;
                    continue;
                }
                _ => {}
            }
            let body = read_body(r, body_len, &self.scan.name)?;
            if opcode == op::CHUNK {
                match chunk_parts(&body) {
                    Some((header, data)) => {
                        self.chunk(at, RECORD_PREFIX + body_len, header, data, false)
                    }
                    None => self.problem(at, "chunk record with a bad header; skipped"),
                }
                continue;
            }
            if opcode == op::FOOTER {
                match parse_record(opcode, &body) {
                    Ok(records::Record::Footer(f)) => self.scan.footer = Some(f),
                    _ => self.problem(at, "bad footer record"),
                }
                let mut end = [0u8; 8];
                let n = read_up_to(r, &mut end).map_err(io(Path::new(&self.scan.name)))?;
                if n < 8 || end != mcap::MAGIC[..] {
                    self.scan.stop = Some(Stop {
                        offset: pos,
                        reason: "footer not followed by the end magic".into(),
                    });
                } else if pos + 8 != len {
                    self.problem(pos + 8, format!("{} bytes after the end magic", len - pos - 8));
                }
                return Ok(());
            }
            match parse_record(opcode, &body) {
                Ok(records::Record::Header(h)) => {
                    if at != 8 {
                        self.problem(at, "header record not at the start");
                    }
                    self.scan.profile = Some(h.profile);
                    self.scan.library = Some(h.library);
                }
                Ok(records::Record::Schema { header, data }) => self.add_schema(at, header, &data),
                Ok(records::Record::Channel(ch)) => self.add_channel(at, ch),
                Ok(records::Record::Statistics(s)) => self.scan.statistics = Some(s),
                Ok(records::Record::Metadata(m)) => {
                    if !in_summary {
                        self.scan.metadata.push(m);
                    }
                }
                Ok(records::Record::ChunkIndex(ci)) => self.scan.chunk_indexes.push(ci),
                Ok(records::Record::DataEnd(_)) => {
                    self.scan.data_end = true;
                    in_summary = true;
                }
                Ok(_) => {}
                Err(e) => {
                    self.problem(at, format!("record 0x{opcode:02x} unreadable, skipped: {e}"))
                }
            }
        }
    }
}

/// Hands every record inside a chunk to `each` (opcode, body), decompressing and checking the
/// CRC (when not 0) with the `mcap` crate's streaming reader. Inner records are bounded by the
/// chunk's own size claims, so a corrupt length cannot make it allocate more than that.
fn chunk_records(
    header: &records::ChunkHeader,
    data: &[u8],
    max_bytes: u64,
    mut each: impl FnMut(u8, &[u8]) -> Result<(), mcap::McapError>,
) -> Result<(), mcap::McapError> {
    use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let limit =
        if header.compression.is_empty() { data.len() as u64 } else { header.uncompressed_size };
    let limit = usize::try_from(limit.min(max_bytes)).unwrap_or(usize::MAX).max(data.len()) + 64;
    // One chunk record on its own, as the streaming reader expects to find it in a file.
    let mut body = Vec::with_capacity(data.len() + 64);
    body.extend_from_slice(&header.message_start_time.to_le_bytes());
    body.extend_from_slice(&header.message_end_time.to_le_bytes());
    body.extend_from_slice(&header.uncompressed_size.to_le_bytes());
    body.extend_from_slice(&header.uncompressed_crc.to_le_bytes());
    body.extend_from_slice(&(header.compression.len() as u32).to_le_bytes());
    body.extend_from_slice(header.compression.as_bytes());
    body.extend_from_slice(&(data.len() as u64).to_le_bytes());
    body.extend_from_slice(data);
    let mut stream = Vec::with_capacity(body.len() + 9);
    stream.push(op::CHUNK);
    stream.extend_from_slice(&(body.len() as u64).to_le_bytes());
    stream.extend_from_slice(&body);
    drop(body);
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_skip_end_magic(true)
            .with_validate_chunk_crcs(true)
            .with_record_length_limit(limit),
    );
    let mut input: &[u8] = &stream;
    while let Some(event) = reader.next_event() {
        match event? {
            LinearReadEvent::ReadRequest(need) => {
                let n = need.min(input.len());
                reader.insert(n).copy_from_slice(&input[..n]);
                reader.notify_read(n);
                input = &input[n..];
            }
            LinearReadEvent::Record { opcode, data } => each(opcode, data)?,
        }
    }
    Ok(())
}

/// The header and the (possibly cut) compressed data of a chunk record body.
fn chunk_parts(body: &[u8]) -> Option<(records::ChunkHeader, &[u8])> {
    use binrw_free::read_chunk_header;
    let (header, used) = read_chunk_header(body)?;
    let data = body.get(used..)?;
    let data =
        &data[..data.len().min(usize::try_from(header.compressed_size).unwrap_or(usize::MAX))];
    Some((header, data))
}

/// The chunk header, parsed by hand so that a cut chunk (too short for `parse_record`) works.
mod binrw_free {
    use mcap::records::ChunkHeader;

    pub fn read_chunk_header(b: &[u8]) -> Option<(ChunkHeader, usize)> {
        let u64_at =
            |i: usize| b.get(i..i + 8).and_then(|s| s.try_into().ok()).map(u64::from_le_bytes);
        let u32_at =
            |i: usize| b.get(i..i + 4).and_then(|s| s.try_into().ok()).map(u32::from_le_bytes);
        let message_start_time = u64_at(0)?;
        let message_end_time = u64_at(8)?;
        let uncompressed_size = u64_at(16)?;
        let uncompressed_crc = u32_at(24)?;
        let clen = usize::try_from(u32_at(28)?).ok()?;
        let compression =
            std::str::from_utf8(b.get(32..32usize.checked_add(clen)?)?).ok()?.to_owned();
        let at = 32 + clen;
        let compressed_size = u64_at(at)?;
        Some((
            ChunkHeader {
                message_start_time,
                message_end_time,
                uncompressed_size,
                uncompressed_crc,
                compression,
                compressed_size,
            },
            at + 8,
        ))
    }
}

fn read_up_to<R: Read>(r: &mut R, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match r.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

fn read_body<R: Read>(r: &mut R, len: u64, name: &str) -> Result<Vec<u8>, ReadError> {
    let len = usize::try_from(len).map_err(|_| ReadError::Io {
        path: name.into(),
        source: std::io::Error::other("record does not fit in memory"),
    })?;
    let mut body = vec![0u8; len];
    r.read_exact(&mut body).map_err(io(Path::new(name)))?;
    Ok(body)
}

/// Scans MCAP bytes held in memory.
pub fn scan_bytes(name: &str, bytes: &[u8], options: &ReadOptions) -> Result<FileScan, ReadError> {
    let mut s =
        Scanner { options, scan: FileScan { name: name.to_owned(), ..FileScan::default() } };
    s.run(&mut Cursor::new(bytes), bytes.len() as u64)?;
    Ok(s.scan)
}

/// Scans an MCAP file.
pub fn scan_file(path: &Path, options: &ReadOptions) -> Result<FileScan, ReadError> {
    let file = File::open(path).map_err(io(path))?;
    let len = file.metadata().map_err(io(path))?.len();
    let mut s = Scanner {
        options,
        scan: FileScan { name: path.display().to_string(), ..FileScan::default() },
    };
    s.run(&mut BufReader::with_capacity(1 << 16, file), len)?;
    Ok(s.scan)
}

#[derive(Debug, Clone)]
enum Source {
    File(PathBuf),
    Bytes(Arc<[u8]>),
}

/// One topic of a bag (its channels in every file, merged by name).
#[derive(Debug, Clone, PartialEq)]
pub struct TopicInfo {
    pub name: String,
    pub type_name: String,
    pub schema_encoding: String,
    pub schema: Vec<u8>,
    pub message_encoding: String,
    /// The raw `offered_qos_profiles` channel metadata.
    pub qos_yaml: String,
    pub qos: Result<Vec<Qos>, QosError>,
    pub type_hash: String,
    /// Our type, when we can decode it (`cdr` and a known schema name).
    pub kind: Option<Kind>,
    pub count: u64,
    pub first_ns: u64,
    pub last_ns: u64,
}

/// A bag: one `.mcap` file or the files of a rosbag2 directory.
#[derive(Debug, Clone)]
pub struct Bag {
    pub path: PathBuf,
    pub files: Vec<FileScan>,
    /// `metadata.yaml` of a bag directory.
    pub metadata: Option<BagMetadata>,
    pub topics: Vec<TopicInfo>,
    sources: Vec<Source>,
    /// (file, message index in that file) → topic index; in log-time order.
    order: Vec<(u32, u32, u32)>,
    options: ReadOptions,
}

/// One message read from a bag, as stored.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawMessage {
    pub topic: usize,
    pub sequence: u32,
    pub log_time: u64,
    pub publish_time: u64,
    pub data: Vec<u8>,
}

impl Bag {
    /// Opens a `.mcap` file or a rosbag2 bag directory.
    pub fn open(path: &Path) -> Result<Bag, ReadError> {
        Self::open_with(path, ReadOptions::default())
    }

    pub fn open_with(path: &Path, options: ReadOptions) -> Result<Bag, ReadError> {
        let (files, metadata) = if path.is_dir() {
            let yaml = path.join("metadata.yaml");
            let metadata = if yaml.exists() {
                let text = std::fs::read_to_string(&yaml).map_err(io(&yaml))?;
                Some(
                    BagMetadata::parse(&text)
                        .map_err(|source| ReadError::Metadata { path: yaml.clone(), source })?,
                )
            } else {
                None
            };
            let mut files: Vec<PathBuf> = match &metadata {
                Some(m) if !m.relative_file_paths.is_empty() => m
                    .relative_file_paths
                    .iter()
                    .map(|p| path.join(p))
                    .filter(|p| p.exists())
                    .collect(),
                _ => Vec::new(),
            };
            if files.is_empty() {
                // No usable metadata.yaml (a recorder that died before writing it): every .mcap.
                let mut found: Vec<PathBuf> = std::fs::read_dir(path)
                    .map_err(io(path))?
                    .filter_map(|e| e.ok().map(|e| e.path()))
                    .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
                    .collect();
                found.sort();
                files = found;
            }
            if files.is_empty() {
                return Err(ReadError::NoFiles(path.to_owned()));
            }
            (files, metadata)
        } else {
            (vec![path.to_owned()], None)
        };
        let mut scans = Vec::with_capacity(files.len());
        for f in &files {
            scans.push(scan_file(f, &options)?);
        }
        Ok(Self::assemble(
            path.to_owned(),
            scans,
            files.into_iter().map(Source::File).collect(),
            metadata,
            options,
        ))
    }

    /// A bag from MCAP bytes in memory.
    pub fn from_bytes(bytes: Vec<u8>, options: ReadOptions) -> Result<Bag, ReadError> {
        let scan = scan_bytes("<memory>", &bytes, &options)?;
        Ok(Self::assemble(
            "<memory>".into(),
            vec![scan],
            vec![Source::Bytes(bytes.into())],
            None,
            options,
        ))
    }

    fn assemble(
        path: PathBuf,
        mut files: Vec<FileScan>,
        sources: Vec<Source>,
        metadata: Option<BagMetadata>,
        options: ReadOptions,
    ) -> Bag {
        let mut topics: Vec<TopicInfo> = Vec::new();
        let mut order = Vec::new();
        for (fi, scan) in files.iter_mut().enumerate() {
            let mut channel_topic: BTreeMap<u16, usize> = BTreeMap::new();
            for (id, ch) in &scan.channels {
                let schema = scan.schemas.get(&ch.schema_id);
                let type_name = schema.map_or_else(String::new, |s| s.name.clone());
                let idx = match topics
                    .iter()
                    .position(|t| t.name == ch.topic && t.type_name == type_name)
                {
                    Some(i) => i,
                    None => {
                        let qos_yaml =
                            ch.metadata.get("offered_qos_profiles").cloned().unwrap_or_default();
                        let kind = Kind::from_type_name(&type_name)
                            .filter(|_| ch.message_encoding == "cdr");
                        topics.push(TopicInfo {
                            name: ch.topic.clone(),
                            schema_encoding: schema
                                .map_or_else(String::new, |s| s.encoding.clone()),
                            schema: schema.map_or_else(Vec::new, |s| s.data.clone()),
                            message_encoding: ch.message_encoding.clone(),
                            qos: qos::parse(&qos_yaml),
                            qos_yaml,
                            type_hash: ch
                                .metadata
                                .get("topic_type_hash")
                                .cloned()
                                .unwrap_or_default(),
                            kind,
                            type_name,
                            count: 0,
                            first_ns: u64::MAX,
                            last_ns: 0,
                        });
                        topics.len() - 1
                    }
                };
                channel_topic.insert(*id, idx);
            }
            let mut orphans = 0;
            for (mi, m) in scan.messages.iter().enumerate() {
                match channel_topic.get(&m.channel) {
                    Some(&t) => {
                        let topic = &mut topics[t];
                        topic.count += 1;
                        topic.first_ns = topic.first_ns.min(m.log_time);
                        topic.last_ns = topic.last_ns.max(m.log_time);
                        order.push((fi as u32, mi as u32, t as u32));
                    }
                    None => orphans += 1,
                }
            }
            scan.orphans = orphans;
        }
        let files_ref = &files;
        order.sort_by_key(|&(f, m, _)| files_ref[f as usize].messages[m as usize].log_time);
        Bag { path, files, metadata, topics, sources, order, options }
    }

    pub fn message_count(&self) -> u64 {
        self.order.len() as u64
    }

    /// Log time of the first and last message.
    pub fn time_range(&self) -> Option<(u64, u64)> {
        let first = self.order.first()?;
        let last = self.order.last()?;
        let t = |&(f, m, _): &(u32, u32, u32)| self.files[f as usize].messages[m as usize].log_time;
        Some((t(first), t(last)))
    }

    pub fn topic(&self, name: &str) -> Option<usize> {
        self.topics.iter().position(|t| t.name == name)
    }

    /// Topics we cannot decode (unknown type or not CDR): read raw only.
    pub fn skipped_topics(&self) -> Vec<&TopicInfo> {
        self.topics.iter().filter(|t| t.kind.is_none()).collect()
    }

    /// Whether every file was read to its end.
    pub fn complete(&self) -> bool {
        self.files.iter().all(FileScan::complete)
    }

    /// Every message of the `topics` (all when `None`) in log-time order.
    pub fn messages(&self, topics: Option<&[usize]>) -> Messages<'_> {
        Messages {
            bag: self,
            next: 0,
            topics: topics.map(<[usize]>::to_vec),
            open: None,
            chunk_cache: None,
        }
    }

    /// Typed messages of the topics we can decode, in log-time order; a message that does not
    /// decode is an `Err` item (the iteration goes on).
    pub fn payloads(
        &self,
        topics: Option<&[usize]>,
    ) -> impl Iterator<Item = Result<(RawMessage, Payload), ReadError>> + '_ {
        let known: Vec<usize> = (0..self.topics.len())
            .filter(|&t| self.topics[t].kind.is_some() && topics.is_none_or(|ts| ts.contains(&t)))
            .collect();
        let max = self.options.max_message_bytes;
        self.messages(Some(&known)).map(move |m| {
            let m = m?;
            let kind = self.topics[m.topic].kind.ok_or_else(|| ReadError::Message {
                file: self.path.display().to_string(),
                offset: 0,
                reason: "no decodable type".into(),
            })?;
            match Payload::decode(kind, &m.data, max) {
                Ok(p) => Ok((m, p)),
                Err(e) => Err(ReadError::Message {
                    file: self.path.display().to_string(),
                    offset: m.log_time,
                    reason: format!(
                        "{} on {} at log time {}: {e}",
                        self.topics[m.topic].type_name, self.topics[m.topic].name, m.log_time
                    ),
                }),
            }
        })
    }
}

enum Reader {
    File(BufReader<File>),
    Bytes(Cursor<Arc<[u8]>>),
}

impl Reader {
    fn read_at(&mut self, offset: u64, len: u64, name: &str) -> Result<Vec<u8>, ReadError> {
        let e = |source| ReadError::Io { path: name.into(), source };
        match self {
            Reader::File(f) => {
                f.seek(SeekFrom::Start(offset)).map_err(e)?;
                read_body(f, len, name)
            }
            Reader::Bytes(c) => {
                c.seek(SeekFrom::Start(offset)).map_err(e)?;
                read_body(c, len, name)
            }
        }
    }
}

/// Iterator over a bag's messages in log-time order (see [`Bag::messages`]).
/// (file index, chunk index) in a [`Bag`].
type ChunkKey = (u32, u32);

pub struct Messages<'b> {
    bag: &'b Bag,
    next: usize,
    topics: Option<Vec<usize>>,
    open: Option<(u32, Reader)>,
    /// (file, chunk) → the message data of that chunk, in record order.
    chunk_cache: Option<(ChunkKey, Vec<Vec<u8>>)>,
}

impl Messages<'_> {
    fn reader(&mut self, file: u32) -> Result<&mut Reader, ReadError> {
        if self.open.as_ref().is_none_or(|(f, _)| *f != file) {
            let r = match &self.bag.sources[file as usize] {
                Source::File(p) => Reader::File(BufReader::new(File::open(p).map_err(io(p))?)),
                Source::Bytes(b) => Reader::Bytes(Cursor::new(b.clone())),
            };
            self.open = Some((file, r));
        }
        match &mut self.open {
            Some((_, r)) => Ok(r),
            None => Err(ReadError::NoFiles(self.bag.path.clone())),
        }
    }

    fn data(&mut self, file: u32, m: MsgRef) -> Result<Vec<u8>, ReadError> {
        let scan = &self.bag.files[file as usize];
        let name = scan.name.clone();
        match m.loc {
            Loc::Loose { offset, len } => self.reader(file)?.read_at(offset, len, &name),
            Loc::Chunk { chunk, ordinal } => {
                if self.chunk_cache.as_ref().is_none_or(|(k, _)| *k != (file, chunk)) {
                    let info = scan.chunks[chunk as usize].clone();
                    let avail = info.record_len.min(scan.len - info.offset);
                    let rec = self.reader(file)?.read_at(info.offset, avail, &name)?;
                    let bad = |reason: String| ReadError::Message {
                        file: name.clone(),
                        offset: info.offset,
                        reason,
                    };
                    let body = rec
                        .get(RECORD_PREFIX as usize..)
                        .ok_or_else(|| bad("chunk vanished".into()))?;
                    let (mut header, data) =
                        chunk_parts(body).ok_or_else(|| bad("chunk header unreadable".into()))?;
                    if info.partial {
                        header.compressed_size = data.len() as u64;
                        header.uncompressed_crc = 0;
                    }
                    let mut datas = Vec::new();
                    let r = chunk_records(
                        &header,
                        data,
                        self.bag.options.max_record_bytes,
                        |opcode, body| {
                            if opcode == op::MESSAGE {
                                datas.push(body.get(MESSAGE_HEADER..).unwrap_or_default().to_vec());
                            }
                            Ok(())
                        },
                    );
                    if let Err(e) = r
                        && !info.partial
                    {
                        return Err(bad(e.to_string()));
                    }
                    self.chunk_cache = Some(((file, chunk), datas));
                }
                self.chunk_cache
                    .as_ref()
                    .and_then(|(_, d)| d.get(ordinal as usize).cloned())
                    .ok_or_else(|| ReadError::Message {
                        file: name,
                        offset: 0,
                        reason: "message missing from its chunk on re-read".into(),
                    })
            }
        }
    }
}

impl Iterator for Messages<'_> {
    type Item = Result<RawMessage, ReadError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            let &(file, mi, topic) = self.bag.order.get(self.next)?;
            self.next += 1;
            if self.topics.as_ref().is_some_and(|ts| !ts.contains(&(topic as usize))) {
                continue;
            }
            let m = self.bag.files[file as usize].messages[mi as usize];
            return Some(self.data(file, m).map(|data| RawMessage {
                topic: topic as usize,
                sequence: m.sequence,
                log_time: m.log_time,
                publish_time: m.publish_time,
                data,
            }));
        }
    }
}

/// What [`read_all`] found.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ReadReport {
    pub messages: u64,
    pub decoded: u64,
    pub undecodable: u64,
    pub complete: bool,
}

/// The fuzzable entry point: scans `bytes`, reads every message and decodes those of our types.
/// Any input gives a value or a typed error, never a panic.
pub fn read_all(bytes: &[u8]) -> Result<ReadReport, ReadError> {
    let options = ReadOptions { max_record_bytes: 64 << 20, max_message_bytes: 16 << 20 };
    let bag = Bag::from_bytes(bytes.to_vec(), options)?;
    let mut report = ReadReport { complete: bag.complete(), ..ReadReport::default() };
    for m in bag.messages(None) {
        let m = m?;
        report.messages += 1;
        if let Some(kind) = bag.topics[m.topic].kind {
            match Payload::decode(kind, &m.data, 16 << 20) {
                Ok(_) => report.decoded += 1,
                Err(_) => report.undecodable += 1,
            }
        }
    }
    Ok(report)
}
