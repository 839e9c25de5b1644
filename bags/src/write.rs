//! The rosbag2-compatible MCAP writer.
//!
//! Conventions of `rosbag2_storage_mcap` (ROS2.md §2.7): profile `ros2`, one schema per type
//! (encoding `ros2msg`, the full text with its dependencies), one channel per topic (message
//! encoding `cdr`, metadata `offered_qos_profiles` and `topic_type_hash`), `log_time` = receive
//! time, `publish_time` = the message's header stamp, and at the end a `rosbag2` metadata record
//! holding the bag's `metadata.yaml`, then the summary with statistics.
//!
//! Crash safety: chunks are assembled in memory (`disable_seeking`) and written to the
//! unbuffered file in one piece when they close, so a writer killed at any moment leaves a file
//! whose complete chunks (and everything before them) are intact; [`crate::repair::recover`]
//! turns it back into a valid bag.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};

use densepcr_msgs::cdr;

use crate::metadata::{BagMetadata, FileInformation, TopicMetadata, VERSION};
use crate::qos::{self, Qos};
use crate::types::{BagMessage, Kind, stamp_nanos};

/// Chunk compression.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Compression {
    #[default]
    Zstd,
    Lz4,
    None,
}

impl Compression {
    pub fn as_str(self) -> &'static str {
        match self {
            Compression::Zstd => "zstd",
            Compression::Lz4 => "lz4",
            Compression::None => "",
        }
    }
}

impl std::str::FromStr for Compression {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "zstd" => Ok(Self::Zstd),
            "lz4" => Ok(Self::Lz4),
            "none" | "" => Ok(Self::None),
            other => Err(format!("unknown compression {other:?} (zstd, lz4, none)")),
        }
    }
}

#[derive(Debug, Clone)]
pub struct WriterOptions {
    pub compression: Compression,
    /// Target uncompressed chunk size in bytes: a chunk closes (and reaches the disk) once it
    /// is larger than this. Smaller chunks lose less on a crash and compress less well.
    pub chunk_size: u64,
    /// zstd level (0 = zstd's default) or lz4 level.
    pub compression_level: u32,
    /// Written as the MCAP header `library`.
    pub library: String,
    /// `ros_distro` in the metadata.
    pub ros_distro: String,
}

impl Default for WriterOptions {
    fn default() -> Self {
        Self {
            compression: Compression::Zstd,
            chunk_size: 1 << 20,
            compression_level: 0,
            library: format!("densepcr-bags/{}", env!("CARGO_PKG_VERSION")),
            ros_distro: "jazzy".into(),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("MCAP: {0}")]
    Mcap(#[from] mcap::McapError),
    #[error("CDR: {0}")]
    Cdr(#[from] cdr::CdrError),
    #[error("topic {topic:?} already has type {existing}, not {requested}")]
    TypeClash { topic: String, existing: String, requested: String },
    #[error("no topic with id {0} in this writer")]
    UnknownTopic(usize),
    #[error("bag directory {0} already exists")]
    DirExists(PathBuf),
}

/// A topic added to a [`BagWriter`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct TopicId(usize);

#[derive(Debug)]
struct Topic {
    channel: u16,
    meta: TopicMetadata,
    sequence: u32,
}

/// What a finished bag holds.
#[derive(Debug, Clone, PartialEq)]
pub struct WriteSummary {
    pub path: PathBuf,
    pub messages: u64,
    pub chunks: u32,
    pub bytes: u64,
    pub metadata: BagMetadata,
}

/// Writes one rosbag2 MCAP file, optionally inside a rosbag2 bag directory.
pub struct BagWriter {
    mcap: mcap::Writer<File>,
    path: PathBuf,
    dir: Option<PathBuf>,
    options: WriterOptions,
    topics: Vec<Topic>,
    schemas: BTreeMap<String, u16>,
    start_ns: Option<u64>,
    end_ns: u64,
    messages: u64,
    scratch: Vec<u8>,
}

impl BagWriter {
    /// A single `.mcap` file (what `ros2 bag play FILE.mcap` opens directly).
    pub fn create(path: &Path, options: WriterOptions) -> Result<Self, WriteError> {
        Self::open(path.to_owned(), None, options)
    }

    /// A rosbag2 bag directory `dir/` with `dir/<name>_0.mcap` and, on finish, `metadata.yaml`.
    pub fn create_dir(dir: &Path, options: WriterOptions) -> Result<Self, WriteError> {
        if dir.exists() {
            return Err(WriteError::DirExists(dir.to_owned()));
        }
        std::fs::create_dir_all(dir)
            .map_err(|source| WriteError::Io { path: dir.to_owned(), source })?;
        let name =
            dir.file_name().map_or_else(|| "bag".into(), |n| n.to_string_lossy().into_owned());
        Self::open(dir.join(format!("{name}_0.mcap")), Some(dir.to_owned()), options)
    }

    fn open(
        path: PathBuf,
        dir: Option<PathBuf>,
        options: WriterOptions,
    ) -> Result<Self, WriteError> {
        let file =
            File::create(&path).map_err(|source| WriteError::Io { path: path.clone(), source })?;
        let mut opts = mcap::WriteOptions::new()
            .profile("ros2")
            .library(options.library.clone())
            .compression(match options.compression {
                Compression::Zstd => Some(mcap::Compression::Zstd),
                Compression::Lz4 => Some(mcap::Compression::Lz4),
                Compression::None => None,
            })
            .chunk_size(Some(options.chunk_size.max(1)))
            // Whole chunks in memory, one write each: see the module doc.
            .disable_seeking(true)
            // One thread: the same bytes on every machine, and the pipeline keeps the cores.
            .compression_threads(0);
        if options.compression_level != 0 {
            opts = opts.compression_level(options.compression_level);
        }
        let mcap = opts.create(file)?;
        Ok(Self {
            mcap,
            path,
            dir,
            options,
            topics: Vec::new(),
            schemas: BTreeMap::new(),
            start_ns: None,
            end_ns: 0,
            messages: 0,
            scratch: Vec::new(),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Adds (or finds) topic `name` of our message type `kind`, offered with `qos`.
    pub fn add_topic(
        &mut self,
        name: &str,
        kind: Kind,
        qos: &[Qos],
    ) -> Result<TopicId, WriteError> {
        self.add_topic_raw(
            name,
            &kind.type_name(),
            "ros2msg",
            kind.schema_text().as_bytes(),
            &qos::to_yaml(qos),
            kind.type_hash(),
        )
    }

    /// Adds a topic of any type, with its schema and `offered_qos_profiles` YAML as given (to
    /// copy topics of types we do not know, as `recover` does).
    pub fn add_topic_raw(
        &mut self,
        name: &str,
        type_name: &str,
        schema_encoding: &str,
        schema: &[u8],
        qos_yaml: &str,
        type_hash: &str,
    ) -> Result<TopicId, WriteError> {
        if let Some(i) = self.topics.iter().position(|t| t.meta.name == name) {
            let existing = &self.topics[i].meta.type_name;
            if existing != type_name {
                return Err(WriteError::TypeClash {
                    topic: name.to_owned(),
                    existing: existing.clone(),
                    requested: type_name.to_owned(),
                });
            }
            return Ok(TopicId(i));
        }
        let schema_id = match self.schemas.get(type_name) {
            Some(&id) => id,
            None => {
                let id = self.mcap.add_schema(type_name, schema_encoding, schema)?;
                self.schemas.insert(type_name.to_owned(), id);
                id
            }
        };
        // A copied topic's profiles are rewritten in the form every distro plays (`qos`
        // module docs); text we cannot parse is kept as given, and `bag check` reports it.
        let parsed = qos::parse(qos_yaml);
        let qos_text = match &parsed {
            Ok(p) if !qos_yaml.trim().is_empty() => qos::to_yaml(p),
            _ => qos_yaml.to_owned(),
        };
        let mut metadata = BTreeMap::new();
        metadata.insert("offered_qos_profiles".to_owned(), qos_text);
        metadata.insert("topic_type_hash".to_owned(), type_hash.to_owned());
        let channel = self.mcap.add_channel(schema_id, name, "cdr", &metadata)?;
        self.topics.push(Topic {
            channel,
            meta: TopicMetadata {
                name: name.to_owned(),
                type_name: type_name.to_owned(),
                serialization_format: "cdr".into(),
                offered_qos_profiles: parsed.unwrap_or_default(),
                type_description_hash: type_hash.to_owned(),
                message_count: 0,
            },
            sequence: 0,
        });
        Ok(TopicId(self.topics.len() - 1))
    }

    /// Writes a typed message received at `log_time_ns`; its stamp becomes `publish_time`.
    pub fn write<M: BagMessage>(
        &mut self,
        topic: TopicId,
        msg: &M,
        log_time_ns: u64,
    ) -> Result<(), WriteError> {
        let t = self.topics.get(topic.0).ok_or(WriteError::UnknownTopic(topic.0))?;
        let requested = M::type_name();
        if t.meta.type_name != requested {
            return Err(WriteError::TypeClash {
                topic: t.meta.name.clone(),
                existing: t.meta.type_name.clone(),
                requested,
            });
        }
        let mut buf = std::mem::take(&mut self.scratch);
        cdr::encode_into(msg, &mut buf)?;
        let r = self.write_raw(topic, &buf, log_time_ns, stamp_nanos(msg.stamp()));
        self.scratch = buf;
        r
    }

    /// Writes serialized CDR (with its encapsulation header) as it is.
    pub fn write_raw(
        &mut self,
        topic: TopicId,
        cdr: &[u8],
        log_time_ns: u64,
        publish_time_ns: u64,
    ) -> Result<(), WriteError> {
        let t = self.topics.get_mut(topic.0).ok_or(WriteError::UnknownTopic(topic.0))?;
        let header = mcap::records::MessageHeader {
            channel_id: t.channel,
            sequence: t.sequence,
            log_time: log_time_ns,
            publish_time: publish_time_ns,
        };
        t.sequence = t.sequence.wrapping_add(1);
        self.mcap.write_to_known_channel(&header, cdr)?;
        t.meta.message_count += 1;
        self.messages += 1;
        self.start_ns = Some(self.start_ns.map_or(log_time_ns, |s| s.min(log_time_ns)));
        self.end_ns = self.end_ns.max(log_time_ns);
        Ok(())
    }

    /// Closes the open chunk so that everything written so far is on disk (in the OS).
    pub fn flush(&mut self) -> Result<(), WriteError> {
        Ok(self.mcap.flush()?)
    }

    fn bag_metadata(&self) -> BagMetadata {
        let file_name =
            self.path.file_name().map_or_else(String::new, |n| n.to_string_lossy().into_owned());
        let start = self.start_ns.unwrap_or(0);
        let duration = self.end_ns.saturating_sub(start);
        BagMetadata {
            version: VERSION,
            storage_identifier: "mcap".into(),
            duration_ns: duration,
            starting_time_ns: start,
            message_count: self.messages,
            topics: self.topics.iter().map(|t| t.meta.clone()).collect(),
            // Chunk compression is the storage plugin's business: rosbag2 leaves these empty.
            compression_format: String::new(),
            compression_mode: String::new(),
            relative_file_paths: vec![file_name.clone()],
            files: vec![FileInformation {
                path: file_name,
                starting_time_ns: start,
                duration_ns: duration,
                message_count: self.messages,
            }],
            ros_distro: self.options.ros_distro.clone(),
        }
    }

    /// Writes the metadata record, the summary and the footer; writes `metadata.yaml` for a
    /// bag directory.
    pub fn finish(mut self) -> Result<WriteSummary, WriteError> {
        let metadata = self.bag_metadata();
        let mut record = BTreeMap::new();
        record.insert("serialized_metadata".to_owned(), metadata.to_serialized());
        self.mcap.write_metadata(&mcap::records::Metadata {
            name: "rosbag2".into(),
            metadata: record,
        })?;
        let summary = self.mcap.finish()?;
        let chunks = summary.stats.as_ref().map_or(0, |s| s.chunk_count);
        let file = self.mcap.into_inner();
        file.sync_all().map_err(|source| WriteError::Io { path: self.path.clone(), source })?;
        let bytes = file.metadata().map(|m| m.len()).unwrap_or(0);
        if let Some(dir) = &self.dir {
            let yaml = dir.join("metadata.yaml");
            std::fs::write(&yaml, metadata.to_yaml())
                .map_err(|source| WriteError::Io { path: yaml, source })?;
        }
        Ok(WriteSummary {
            path: self.dir.clone().unwrap_or_else(|| self.path.clone()),
            messages: self.messages,
            chunks,
            bytes,
            metadata,
        })
    }
}
