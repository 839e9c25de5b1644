//! rosbag2's `metadata.yaml`, written beside our MCAP files and stored in the `rosbag2` metadata
//! record; read to find the files of a bag directory and their QoS.
//!
//! Field order and nesting are `convert<BagMetadata>::encode` of
//! `rosbag2_storage/include/rosbag2_storage/yaml.hpp`. We write version 8, the newest that
//! Humble and Jazzy both read:
//! - Humble (ros2/rosbag2 branch `humble`, `rosbag2_storage/src/rosbag2_storage/metadata_io.cpp`,
//!   `convert<TopicMetadata>::decode`, line 71) reads `offered_qos_profiles` with
//!   `.as<std::string>()` for every version from 4 up, so version 9's sequence fails there; it
//!   reads no field newer than version 5 (`files`, line 225) and ignores the rest.
//! - Jazzy (branch `jazzy`, `rosbag2_storage/include/rosbag2_storage/yaml.hpp`) reads the
//!   string for versions 4-8 (`convert<TopicMetadata>::decode`, lines 133-135), and needs
//!   `type_description_hash` from 7, `custom_data` from 6 and `ros_distro` from 8
//!   (`convert<BagMetadata>::decode`, lines 300-305).
//!
//! The string holds the integer-enum QoS of [`crate::qos::to_yaml`].

use saphyr::{LoadableYamlNode, Yaml};

use crate::qos::{self, Qos};

/// The bag format version we write: 8, read by Humble and Jazzy alike (module docs).
pub const VERSION: i64 = 8;

#[derive(Debug, Clone, PartialEq, Default)]
pub struct TopicMetadata {
    pub name: String,
    pub type_name: String,
    pub serialization_format: String,
    pub offered_qos_profiles: Vec<Qos>,
    pub type_description_hash: String,
    pub message_count: u64,
}

#[derive(Debug, Clone, PartialEq, Default)]
pub struct FileInformation {
    pub path: String,
    pub starting_time_ns: u64,
    pub duration_ns: u64,
    pub message_count: u64,
}

#[derive(Debug, Clone, PartialEq, Default)]
pub struct BagMetadata {
    pub version: i64,
    pub storage_identifier: String,
    pub duration_ns: u64,
    pub starting_time_ns: u64,
    pub message_count: u64,
    pub topics: Vec<TopicMetadata>,
    pub compression_format: String,
    pub compression_mode: String,
    pub relative_file_paths: Vec<String>,
    pub files: Vec<FileInformation>,
    pub ros_distro: String,
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MetadataError {
    #[error("metadata.yaml is not valid YAML: {0}")]
    Yaml(String),
    #[error("metadata.yaml has no rosbag2_bagfile_information map")]
    NoBagInformation,
    #[error("metadata.yaml field {0:?} is missing or has a bad value")]
    BadField(&'static str),
    #[error("metadata.yaml topic {topic:?}: {source}")]
    Qos { topic: String, source: qos::QosError },
}

/// A YAML scalar as yaml-cpp would emit it: plain when unambiguous, else double-quoted.
pub(crate) fn scalar(s: &str) -> String {
    let plain = !s.is_empty()
        && s.chars().all(|c| c.is_ascii_alphanumeric() || "_/.-+".contains(c))
        && !s.starts_with(['-', '.', '+'])
        && s.parse::<f64>().is_err()
        && !matches!(
            s.to_ascii_lowercase().as_str(),
            "true" | "false" | "yes" | "no" | "on" | "off" | "null" | "y" | "n" | "nan" | "inf"
        );
    if plain {
        return s.to_owned();
    }
    let mut out = String::with_capacity(s.len() + 2);
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '\t' => out.push_str("\\t"),
            c if (c as u32) < 0x20 => out.push_str(&format!("\\x{:02x}", c as u32)),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

impl BagMetadata {
    /// The inner map (what rosbag2 puts in the `serialized_metadata` record), every line
    /// prefixed by `indent`.
    fn emit_map(&self, indent: &str) -> String {
        let i = indent;
        let mut o = String::new();
        o += &format!("{i}version: {}\n", self.version);
        o += &format!("{i}storage_identifier: {}\n", scalar(&self.storage_identifier));
        o += &format!("{i}duration:\n{i}  nanoseconds: {}\n", self.duration_ns);
        o += &format!(
            "{i}starting_time:\n{i}  nanoseconds_since_epoch: {}\n",
            self.starting_time_ns
        );
        o += &format!("{i}message_count: {}\n", self.message_count);
        if self.topics.is_empty() {
            o += &format!("{i}topics_with_message_count: []\n");
        } else {
            o += &format!("{i}topics_with_message_count:\n");
            for t in &self.topics {
                o += &format!("{i}  - topic_metadata:\n");
                let ti = format!("{i}      ");
                o += &format!("{ti}name: {}\n", scalar(&t.name));
                o += &format!("{ti}type: {}\n", scalar(&t.type_name));
                o += &format!("{ti}serialization_format: {}\n", scalar(&t.serialization_format));
                // One string before version 9; "" for no profiles, as rosbag2 writes it.
                let profiles = if t.offered_qos_profiles.is_empty() {
                    String::new()
                } else {
                    qos::to_yaml(&t.offered_qos_profiles)
                };
                o += &format!("{ti}offered_qos_profiles: {}\n", scalar(&profiles));
                o += &format!("{ti}type_description_hash: {}\n", scalar(&t.type_description_hash));
                o += &format!("{i}    message_count: {}\n", t.message_count);
            }
        }
        o += &format!("{i}compression_format: {}\n", scalar(&self.compression_format));
        o += &format!("{i}compression_mode: {}\n", scalar(&self.compression_mode));
        o += &format!("{i}relative_file_paths:\n");
        for p in &self.relative_file_paths {
            o += &format!("{i}  - {}\n", scalar(p));
        }
        o += &format!("{i}files:\n");
        for f in &self.files {
            o += &format!("{i}  - path: {}\n", scalar(&f.path));
            o += &format!(
                "{i}    starting_time:\n{i}      nanoseconds_since_epoch: {}\n",
                f.starting_time_ns
            );
            o += &format!("{i}    duration:\n{i}      nanoseconds: {}\n", f.duration_ns);
            o += &format!("{i}    message_count: {}\n", f.message_count);
        }
        o += &format!("{i}custom_data: ~\n");
        o += &format!("{i}ros_distro: {}\n", scalar(&self.ros_distro));
        o
    }

    /// `metadata.yaml`.
    pub fn to_yaml(&self) -> String {
        format!("rosbag2_bagfile_information:\n{}", self.emit_map("  "))
    }

    /// The `serialized_metadata` value of the MCAP `rosbag2` metadata record.
    pub fn to_serialized(&self) -> String {
        let s = self.emit_map("");
        s.trim_end().to_owned()
    }

    /// Parses `metadata.yaml` (the wrapped form) or a `serialized_metadata` value (the bare map).
    pub fn parse(text: &str) -> Result<Self, MetadataError> {
        let docs = Yaml::load_from_str(text).map_err(|e| MetadataError::Yaml(e.to_string()))?;
        let root = docs.first().ok_or(MetadataError::NoBagInformation)?;
        let info = root.as_mapping_get("rosbag2_bagfile_information").unwrap_or(root);
        if !info.is_mapping() {
            return Err(MetadataError::NoBagInformation);
        }
        let get = |k: &str| info.as_mapping_get(k);
        let u =
            |y: Option<&Yaml<'_>>| y.and_then(Yaml::as_integer).and_then(|v| u64::try_from(v).ok());
        let s = |y: Option<&Yaml<'_>>| y.and_then(Yaml::as_str).map(str::to_owned);
        let version =
            get("version").and_then(Yaml::as_integer).ok_or(MetadataError::BadField("version"))?;
        let mut topics = Vec::new();
        if let Some(seq) = get("topics_with_message_count").and_then(Yaml::as_sequence) {
            for t in seq {
                let m = t
                    .as_mapping_get("topic_metadata")
                    .ok_or(MetadataError::BadField("topic_metadata"))?;
                let name = s(m.as_mapping_get("name")).ok_or(MetadataError::BadField("name"))?;
                let qos_node = m.as_mapping_get("offered_qos_profiles");
                let offered = match qos_node {
                    None => Ok(Vec::new()),
                    // Before version 9 the profiles were one YAML string.
                    Some(y) if y.as_str().is_some() => qos::parse(y.as_str().unwrap_or_default()),
                    Some(y) => qos::from_node(y),
                }
                .map_err(|source| MetadataError::Qos { topic: name.clone(), source })?;
                topics.push(TopicMetadata {
                    type_name: s(m.as_mapping_get("type"))
                        .ok_or(MetadataError::BadField("type"))?,
                    serialization_format: s(m.as_mapping_get("serialization_format"))
                        .unwrap_or_else(|| "cdr".into()),
                    offered_qos_profiles: offered,
                    type_description_hash: s(m.as_mapping_get("type_description_hash"))
                        .unwrap_or_default(),
                    message_count: u(t.as_mapping_get("message_count")).unwrap_or(0),
                    name,
                });
            }
        }
        let relative_file_paths = get("relative_file_paths")
            .and_then(Yaml::as_sequence)
            .map(|v| v.iter().filter_map(|p| p.as_str().map(str::to_owned)).collect())
            .unwrap_or_default();
        Ok(Self {
            version,
            storage_identifier: s(get("storage_identifier")).unwrap_or_default(),
            duration_ns: u(get("duration").and_then(|d| d.as_mapping_get("nanoseconds")))
                .unwrap_or(0),
            starting_time_ns: u(
                get("starting_time").and_then(|d| d.as_mapping_get("nanoseconds_since_epoch"))
            )
            .unwrap_or(0),
            message_count: u(get("message_count")).unwrap_or(0),
            topics,
            compression_format: s(get("compression_format")).unwrap_or_default(),
            compression_mode: s(get("compression_mode")).unwrap_or_default(),
            relative_file_paths,
            files: Vec::new(),
            ros_distro: s(get("ros_distro")).unwrap_or_default(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scalars_are_quoted_only_when_needed() {
        assert_eq!(scalar("/densepcr/points_1024"), "/densepcr/points_1024");
        assert_eq!(scalar(""), "\"\"");
        assert_eq!(scalar("true"), "\"true\"");
        assert_eq!(scalar("12"), "\"12\"");
        assert_eq!(scalar("a: b"), "\"a: b\"");
    }

    #[test]
    fn round_trip() {
        let m = BagMetadata {
            version: VERSION,
            storage_identifier: "mcap".into(),
            duration_ns: 5,
            starting_time_ns: 1_700_000_000_000_000_000,
            message_count: 2,
            topics: vec![TopicMetadata {
                name: "/image".into(),
                type_name: "sensor_msgs/msg/Image".into(),
                serialization_format: "cdr".into(),
                offered_qos_profiles: vec![Qos::sensor_data()],
                type_description_hash: "RIHS01_00".into(),
                message_count: 2,
            }],
            relative_file_paths: vec!["b_0.mcap".into()],
            files: vec![FileInformation {
                path: "b_0.mcap".into(),
                starting_time_ns: 1,
                duration_ns: 5,
                message_count: 2,
            }],
            ros_distro: "jazzy".into(),
            ..Default::default()
        };
        let back = BagMetadata::parse(&m.to_yaml()).expect("parse");
        assert_eq!(back.topics, m.topics);
        assert_eq!(back.relative_file_paths, m.relative_file_paths);
        assert_eq!(back.starting_time_ns, m.starting_time_ns);
        assert_eq!(BagMetadata::parse(&m.to_serialized()).expect("bare").topics, m.topics);
    }
}
