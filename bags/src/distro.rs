//! `densepcr bag check --distro humble|jazzy`: what one ROS 2 distribution's rosbag2 requires of
//! a bag before `ros2 bag info` and `ros2 bag play` work on it.
//!
//! Each rule is ported from ros2/rosbag2 on that distro's branch; the file is named beside it.
//! rosbag2 decodes YAML with yaml-cpp, whose `as<T>()` converts from a scalar's text and throws
//! at the first field it cannot convert, so a decode here stops at its first problem too and
//! reports it as rosbag2 would fail: one error per channel, per QoS string and per metadata
//! file. Conversions follow yaml-cpp's `convert<T>::decode` (`include/yaml-cpp/node/convert.h`):
//! integers parse the whole text (unsigned ones refuse a leading `-`), booleans take
//! `true/false/yes/no/on/off/y/n` in lower, upper or capitalised case, a string is any scalar
//! (a null node reads as `"null"`), and a missing key throws.
//!
//! Written by hand: no crate knows rosbag2's rules.

use std::fmt;
use std::path::Path;

use saphyr::{LoadableYamlNode, Scalar, Yaml};

use crate::read::Bag;
use crate::repair::{Finding, Severity};

/// A ROS 2 distribution whose rosbag2 we check against.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Distro {
    /// Humble Hawksbill (ros2/rosbag2 branch `humble`), supported until 2027.
    Humble,
    /// Jazzy Jalisco (ros2/rosbag2 branch `jazzy`).
    Jazzy,
}

impl Distro {
    pub const ALL: [Distro; 2] = [Distro::Humble, Distro::Jazzy];

    pub fn as_str(self) -> &'static str {
        match self {
            Distro::Humble => "humble",
            Distro::Jazzy => "jazzy",
        }
    }
}

impl fmt::Display for Distro {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Distro {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "humble" => Ok(Distro::Humble),
            "jazzy" => Ok(Distro::Jazzy),
            other => Err(format!("unknown distro {other:?} (expected humble or jazzy)")),
        }
    }
}

type R<T> = Result<T, String>;

// --- yaml-cpp's conversions -------------------------------------------------------------------

fn untag<'a, 'i>(y: &'a Yaml<'i>) -> &'a Yaml<'i> {
    match y {
        Yaml::Tagged(_, inner) => untag(inner),
        y => y,
    }
}

/// A scalar's text (`None`: not a scalar). yaml-cpp keeps the text; saphyr resolved it, so the
/// text is rebuilt, which is exact for every form the conversions below distinguish.
fn scalar_text(y: &Yaml<'_>) -> Option<String> {
    match untag(y) {
        Yaml::Value(Scalar::String(s)) => Some(s.to_string()),
        Yaml::Value(Scalar::Integer(i)) => Some(i.to_string()),
        Yaml::Value(Scalar::FloatingPoint(f)) => Some(f.to_string()),
        Yaml::Value(Scalar::Boolean(b)) => Some(b.to_string()),
        Yaml::Representation(s, _, _) => Some(s.to_string()),
        _ => None,
    }
}

fn is_null(y: &Yaml<'_>) -> bool {
    matches!(untag(y), Yaml::Value(Scalar::Null))
}

fn get<'a, 'i>(node: &'a Yaml<'i>, key: &str, path: &str) -> R<&'a Yaml<'i>> {
    untag(node).as_mapping_get(key).ok_or_else(|| format!("{path}{key} is missing"))
}

/// `as<std::string>()`.
fn cpp_string(y: &Yaml<'_>, what: &str) -> R<String> {
    if is_null(y) {
        return Ok("null".into());
    }
    scalar_text(y).ok_or_else(|| format!("{what} is a {}, not a string", kind(y)))
}

fn parse_int_text(t: &str) -> Option<i128> {
    let t = t.trim_end();
    let (neg, body) = match t.strip_prefix('-') {
        Some(b) => (true, b),
        None => (false, t.strip_prefix('+').unwrap_or(t)),
    };
    // The stream has `std::ios::dec` unset, so it also reads 0x… and 0… (octal).
    let v = if let Some(h) = body.strip_prefix("0x").or_else(|| body.strip_prefix("0X")) {
        i128::from_str_radix(h, 16).ok()?
    } else if body.len() > 1 && body.starts_with('0') {
        i128::from_str_radix(&body[1..], 8).ok()?
    } else {
        body.parse::<i128>().ok()?
    };
    Some(if neg { -v } else { v })
}

/// `as<int>()`.
fn cpp_int(y: &Yaml<'_>, what: &str) -> R<i64> {
    let t = scalar_text(y).ok_or_else(|| format!("{what} is a {}, not an integer", kind(y)))?;
    parse_int_text(&t)
        .filter(|v| (i128::from(i32::MIN)..=i128::from(i32::MAX)).contains(v))
        .map(|v| v as i64)
        .ok_or_else(|| format!("{what} is {t:?}, not an integer"))
}

/// `as<uint64_t>()`.
fn cpp_u64(y: &Yaml<'_>, what: &str) -> R<u64> {
    let t = scalar_text(y).ok_or_else(|| format!("{what} is a {}, not an integer", kind(y)))?;
    if t.starts_with('-') {
        return Err(format!("{what} is {t:?}, not an unsigned integer"));
    }
    parse_int_text(&t)
        .and_then(|v| u64::try_from(v).ok())
        .ok_or_else(|| format!("{what} is {t:?}, not an unsigned integer"))
}

/// `as<bool>()`.
fn cpp_bool(y: &Yaml<'_>, what: &str) -> R<bool> {
    let t = scalar_text(y).ok_or_else(|| format!("{what} is a {}, not a boolean", kind(y)))?;
    const NAMES: [(&str, &str); 4] = [("y", "n"), ("yes", "no"), ("true", "false"), ("on", "off")];
    let forms = |w: &str| {
        let mut cap = w.to_owned();
        cap[..1].make_ascii_uppercase();
        [w.to_owned(), w.to_ascii_uppercase(), cap]
    };
    for (yes, no) in NAMES {
        if forms(yes).contains(&t) {
            return Ok(true);
        }
        if forms(no).contains(&t) {
            return Ok(false);
        }
    }
    Err(format!("{what} is {t:?}, not a boolean"))
}

fn cpp_seq<'a, 'i>(y: &'a Yaml<'i>, what: &str) -> R<&'a [Yaml<'i>]> {
    untag(y)
        .as_sequence()
        .map(Vec::as_slice)
        .ok_or_else(|| format!("{what} is a {}, not a sequence", kind(y)))
}

fn kind(y: &Yaml<'_>) -> &'static str {
    match untag(y) {
        Yaml::Sequence(_) => "sequence",
        Yaml::Mapping(_) => "map",
        Yaml::Value(Scalar::Null) => "null",
        _ => "scalar",
    }
}

fn load<'t>(text: &'t str, what: &str) -> R<Yaml<'t>> {
    let docs = Yaml::load_from_str(text)
        .map_err(|e| format!("{what} is not YAML (YAML::Load throws): {e}"))?;
    Ok(docs.into_iter().next().unwrap_or(Yaml::Value(Scalar::Null)))
}

// --- QoS ------------------------------------------------------------------------------------

fn duration(p: &Yaml<'_>, key: &str, at: &str) -> R<()> {
    let d = get(p, key, at)?;
    cpp_u64(get(d, "sec", &format!("{at}{key}."))?, &format!("{at}{key}.sec"))?;
    cpp_u64(get(d, "nsec", &format!("{at}{key}."))?, &format!("{at}{key}.nsec"))?;
    Ok(())
}

/// The fields both distros decode alike: the three durations and the namespace flag.
fn times_and_flag(p: &Yaml<'_>, at: &str) -> R<()> {
    for key in ["deadline", "lifespan", "liveliness_lease_duration"] {
        duration(p, key, at)?;
    }
    let flag = "avoid_ros_namespace_conventions";
    cpp_bool(get(p, flag, at)?, &format!("{at}{flag}")).map(|_| ())
}

/// Humble: `convert<Rosbag2QoS>::decode`, `rosbag2_transport/src/rosbag2_transport/qos.cpp`
/// (lines 82-101), each policy `.as<int>()`.
fn humble_profile(p: &Yaml<'_>, at: &str) -> R<()> {
    for key in ["history", "reliability", "durability", "liveliness"] {
        let v = get(p, key, at)?;
        cpp_int(v, &format!("{at}{key}")).map_err(|e| {
            format!("{e} (Humble reads policies as integers; the names are bag version 9's)")
        })?;
    }
    cpp_int(get(p, "depth", at)?, &format!("{at}depth"))?;
    times_and_flag(p, at)
}

const HISTORY: [&str; 4] = ["system_default", "keep_last", "keep_all", "unknown"];
const RELIABILITY: [&str; 5] =
    ["system_default", "reliable", "best_effort", "unknown", "best_available"];
const DURABILITY: [&str; 5] =
    ["system_default", "transient_local", "volatile", "unknown", "best_available"];
const LIVELINESS: [&str; 5] =
    ["system_default", "automatic", "manual_by_topic", "unknown", "best_available"];

/// Jazzy: `convert<rclcpp::QoS>::decode`, `rosbag2_storage/src/rosbag2_storage/qos.cpp` (lines
/// 167-213): the integer form when `history` is an integer in `0..=3`, the names otherwise.
/// A name `rmw_qos_*_from_str` does not know becomes `UNKNOWN` without an error; that is a
/// warning (`names`).
fn jazzy_profile(p: &Yaml<'_>, at: &str, names: &mut Vec<String>) -> R<()> {
    let h = get(p, "history", at)?;
    let int_form = cpp_int(h, "").is_ok_and(|v| (0..=3).contains(&v));
    let mut keep_last = false;
    let policies: [(&str, &[&str]); 4] = [
        ("history", &HISTORY),
        ("reliability", &RELIABILITY),
        ("durability", &DURABILITY),
        ("liveliness", &LIVELINESS),
    ];
    for (key, known) in policies {
        let v = get(p, key, at)?;
        if int_form {
            let n = cpp_int(v, &format!("{at}{key}"))?;
            if key == "history" {
                keep_last = n == 1;
            }
        } else {
            let s = cpp_string(v, &format!("{at}{key}"))?;
            if !known.contains(&s.as_str()) {
                names.push(format!("{at}{key} {s:?} is no rmw policy name (read as unknown)"));
            }
            if key == "history" {
                keep_last = s == "keep_last";
            }
        }
    }
    if keep_last {
        cpp_int(get(p, "depth", at)?, &format!("{at}depth"))?;
    }
    times_and_flag(p, at)
}

fn profiles(distro: Distro, node: &Yaml<'_>, what: &str, names: &mut Vec<String>) -> R<()> {
    // `convert<std::vector<T>>::decode` returns false (and `as` throws) unless a sequence.
    for (i, p) in cpp_seq(node, what)?.iter().enumerate() {
        let at = format!("{what}[{i}].");
        match distro {
            Distro::Humble => humble_profile(p, &at)?,
            Distro::Jazzy => jazzy_profile(p, &at, names)?,
        }
    }
    Ok(())
}

/// An `offered_qos_profiles` string. Humble: `publisher_qos_for_topic` in
/// `rosbag2_transport/src/rosbag2_transport/player.cpp` (lines 78-84): empty means the default,
/// else `YAML::Load(..).as<std::vector<Rosbag2QoS>>()`. Jazzy: `to_rclcpp_qos_vector` in
/// `rosbag2_storage/src/rosbag2_storage/qos.cpp` (lines 447-452), the same shape.
fn qos_string(distro: Distro, text: &str, what: &str, names: &mut Vec<String>) -> R<()> {
    if text.is_empty() {
        return Ok(());
    }
    profiles(distro, &load(text, what)?, what, names)
}

// --- metadata.yaml --------------------------------------------------------------------------

/// `convert<BagMetadata>::decode`: Humble `rosbag2_storage/src/rosbag2_storage/metadata_io.cpp`
/// (lines 206-229, topics 65-76, files 139-147), Jazzy
/// `rosbag2_storage/include/rosbag2_storage/yaml.hpp` (lines 277-307, topics 125-143).
fn bag_metadata(distro: Distro, m: &Yaml<'_>, what: &str, names: &mut Vec<String>) -> R<i64> {
    let at = format!("{what}: ");
    let version = cpp_int(get(m, "version", &at)?, &format!("{at}version"))?;
    cpp_string(get(m, "storage_identifier", &at)?, &format!("{at}storage_identifier"))?;
    let ns = |m: &Yaml<'_>, key: &str, inner: &str| -> R<()> {
        let d = get(m, key, &at)?;
        cpp_u64(get(d, inner, &format!("{at}{key}."))?, &format!("{at}{key}.{inner}")).map(|_| ())
    };
    ns(m, "duration", "nanoseconds")?;
    ns(m, "starting_time", "nanoseconds_since_epoch")?;
    cpp_u64(get(m, "message_count", &at)?, &format!("{at}message_count"))?;
    let topics = cpp_seq(
        get(m, "topics_with_message_count", &at)?,
        &format!("{at}topics_with_message_count"),
    )?;
    for (i, t) in topics.iter().enumerate() {
        let tat = format!("{at}topics_with_message_count[{i}].");
        let tm = get(t, "topic_metadata", &tat)?;
        let mat = format!("{tat}topic_metadata.");
        for key in ["name", "type", "serialization_format"] {
            cpp_string(get(tm, key, &mat)?, &format!("{mat}{key}"))?;
        }
        let q = format!("{mat}offered_qos_profiles");
        match distro {
            Distro::Jazzy if version >= 9 => {
                profiles(distro, get(tm, "offered_qos_profiles", &mat)?, &q, names)?;
            }
            _ if version >= 4 => {
                let v = get(tm, "offered_qos_profiles", &mat)?;
                let s = cpp_string(v, &q).map_err(|e| {
                    if distro == Distro::Humble && version >= 9 {
                        format!("{e}: Humble reads it as one string for every version from 4 up")
                    } else {
                        e
                    }
                })?;
                // Humble parses the string when playing; Jazzy when reading the metadata.
                qos_string(distro, &s, &q, names)?;
            }
            _ => {}
        }
        if distro == Distro::Jazzy && version >= 7 {
            cpp_string(
                get(tm, "type_description_hash", &mat)?,
                &format!("{mat}type_description_hash"),
            )?;
        }
        cpp_u64(get(t, "message_count", &tat)?, &format!("{tat}message_count"))?;
    }
    let paths = cpp_seq(get(m, "relative_file_paths", &at)?, &format!("{at}relative_file_paths"))?;
    for (i, p) in paths.iter().enumerate() {
        cpp_string(p, &format!("{at}relative_file_paths[{i}]"))?;
    }
    if version >= 3 {
        cpp_string(get(m, "compression_format", &at)?, &format!("{at}compression_format"))?;
        cpp_string(get(m, "compression_mode", &at)?, &format!("{at}compression_mode"))?;
    }
    if version >= 5 {
        let files = cpp_seq(get(m, "files", &at)?, &format!("{at}files"))?;
        for (i, f) in files.iter().enumerate() {
            let fat = format!("{at}files[{i}].");
            cpp_string(get(f, "path", &fat)?, &format!("{fat}path"))?;
            let st = get(f, "starting_time", &fat)?;
            cpp_u64(
                get(st, "nanoseconds_since_epoch", &format!("{fat}starting_time."))?,
                &format!("{fat}starting_time.nanoseconds_since_epoch"),
            )?;
            let d = get(f, "duration", &fat)?;
            cpp_u64(
                get(d, "nanoseconds", &format!("{fat}duration."))?,
                &format!("{fat}duration.nanoseconds"),
            )?;
            cpp_u64(get(f, "message_count", &fat)?, &format!("{fat}message_count"))?;
        }
    }
    if distro == Distro::Jazzy && version >= 6 {
        // `convert<unordered_map<string, string>>::decode` iterates the node: a null is empty.
        let c = get(m, "custom_data", &at)?;
        if let Some(map) = untag(c).as_mapping() {
            for (k, v) in map {
                cpp_string(k, &format!("{at}custom_data key"))?;
                cpp_string(v, &format!("{at}custom_data value"))?;
            }
        } else if !is_null(c) {
            return Err(format!("{at}custom_data is a {}, not a map", kind(c)));
        }
    }
    if distro == Distro::Jazzy && version >= 8 {
        cpp_string(get(m, "ros_distro", &at)?, &format!("{at}ros_distro"))?;
    }
    Ok(version)
}

// --- the check ------------------------------------------------------------------------------

/// Every problem `ros2 bag info` or `ros2 bag play` of `distro` would meet on `bag`, as errors;
/// unrecognised policy names and a missing storage plugin as warnings. Findings name the
/// distro and the source file of the rule.
pub fn check(bag: &Bag, distro: Distro) -> Vec<Finding> {
    let mut out = Vec::new();
    let d = distro.as_str();
    let mut err = |what: String| out.push(Finding { severity: Severity::Error, what });
    let mut names = Vec::new();
    let mcap_cpp = "rosbag2_storage_mcap/src/mcap_storage.cpp";
    for f in &bag.files {
        let n = &f.name;
        if f.statistics.is_none() {
            // `mcap_reader_->statistics().value()` throws `bad_optional_access`.
            err(format!(
                "{d}: {n}: no statistics record, so reading the bag's metadata throws ({mcap_cpp})"
            ));
        }
        if distro == Distro::Jazzy {
            // `read_metadata` decodes the `rosbag2` record's `serialized_metadata` when present.
            for rec in f.metadata.iter().filter(|m| m.name == "rosbag2") {
                let Some(text) = rec.metadata.get("serialized_metadata") else { continue };
                if text.is_empty() {
                    continue;
                }
                let what = format!("{n}: rosbag2 record");
                if let Err(e) =
                    load(text, &what).and_then(|m| bag_metadata(distro, &m, &what, &mut names))
                {
                    err(format!(
                        "{d}: {e} ({mcap_cpp}, read_metadata, and rosbag2_storage/include/rosbag2_storage/yaml.hpp)"
                    ));
                }
            }
        }
        for ch in f.channels.values() {
            let t = &ch.topic;
            if !f.schemas.contains_key(&ch.schema_id) {
                err(format!(
                    "{d}: {n}: channel {t:?} has no schema, and reading the metadata throws ({mcap_cpp})"
                ));
            }
            let Some(text) = ch.metadata.get("offered_qos_profiles") else { continue };
            let what = format!("{n}: channel {t:?} offered_qos_profiles");
            if let Err(e) = qos_string(distro, text, &what, &mut names) {
                let (when, src) = match distro {
                    Distro::Humble => (
                        "`ros2 bag play` aborts",
                        "rosbag2_transport/src/rosbag2_transport/player.cpp, qos.cpp",
                    ),
                    Distro::Jazzy => {
                        ("opening the bag throws", "rosbag2_storage/src/rosbag2_storage/qos.cpp")
                    }
                };
                err(format!("{d}: {e}; {when} ({src})"));
            }
        }
    }
    if bag.path.is_dir() {
        let yaml = bag.path.join("metadata.yaml");
        match std::fs::read_to_string(&yaml) {
            Err(e) => err(format!("{d}: {}: unreadable: {e}", yaml.display())),
            Ok(text) => {
                let src = match distro {
                    Distro::Humble => "rosbag2_storage/src/rosbag2_storage/metadata_io.cpp",
                    Distro::Jazzy => "rosbag2_storage/include/rosbag2_storage/yaml.hpp",
                };
                let r = load(&text, "metadata.yaml").and_then(|root| {
                    let info = get(&root, "rosbag2_bagfile_information", "metadata.yaml: ")?;
                    bag_metadata(distro, info, "metadata.yaml", &mut names)?;
                    let paths = cpp_seq(get(info, "relative_file_paths", "")?, "")?;
                    for p in paths {
                        let p = cpp_string(p, "")?;
                        if !bag.path.join(&p).is_file() {
                            return Err(format!("metadata.yaml: relative_file_paths names {p:?}, which is not in the bag directory"));
                        }
                    }
                    Ok(())
                });
                if let Err(e) = r {
                    err(format!("{d}: {e}; `ros2 bag info` and `play` fail ({src})"));
                }
            }
        }
    }
    for w in names {
        out.push(Finding { severity: Severity::Warning, what: format!("{d}: {w}") });
    }
    if distro == Distro::Humble {
        out.push(Finding {
            severity: Severity::Warning,
            what: "humble: MCAP needs the storage plugin package ros-humble-rosbag2-storage-mcap \
                   (Humble's default storage is sqlite3)"
                .into(),
        });
    }
    out
}

/// The errors of [`check`] for every distro in [`Distro::ALL`]: empty when the bag plays on all.
pub fn errors(bag: &Bag) -> Vec<Finding> {
    Distro::ALL
        .into_iter()
        .flat_map(|d| check(bag, d))
        .filter(|f| f.severity == Severity::Error)
        .collect()
}

/// [`check`] for a path (a `.mcap` file or a bag directory).
pub fn check_path(path: &Path, distro: Distro) -> Result<Vec<Finding>, crate::ReadError> {
    Ok(check(&Bag::open(path)?, distro))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn humble(text: &str) -> R<()> {
        qos_string(Distro::Humble, text, "q", &mut Vec::new())
    }
    fn jazzy(text: &str) -> (R<()>, Vec<String>) {
        let mut names = Vec::new();
        (qos_string(Distro::Jazzy, text, "q", &mut names), names)
    }

    const INTS: &str = "- history: 1\n  depth: 5\n  reliability: 2\n  durability: 2\n  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 0\n    nsec: 0\n  liveliness: 1\n  liveliness_lease_duration:\n    sec: 0\n    nsec: 0\n  avoid_ros_namespace_conventions: false";

    #[test]
    fn integer_profiles_pass_both_and_names_fail_humble_only() {
        assert_eq!(humble(INTS), Ok(()));
        assert_eq!(jazzy(INTS), (Ok(()), vec![]));
        let names = INTS
            .replace("history: 1", "history: keep_last")
            .replace("reliability: 2", "reliability: best_effort")
            .replace("durability: 2", "durability: volatile")
            .replace("liveliness: 1", "liveliness: automatic");
        let e = humble(&names).expect_err("humble reads integers");
        assert!(e.contains("q[0].history is \"keep_last\", not an integer"), "{e}");
        assert_eq!(jazzy(&names), (Ok(()), vec![]));
        let odd = names.replace("best_effort", "bestest");
        assert_eq!(jazzy(&odd).1.len(), 1);
    }

    #[test]
    fn yaml_cpp_conversions() {
        fn y(t: &str) -> Yaml<'_> {
            load(t, "t").expect("yaml")
        }
        assert_eq!(cpp_int(&y("\"12\""), "x"), Ok(12));
        assert_eq!(cpp_int(&y("0x10"), "x"), Ok(16));
        assert!(cpp_int(&y("1.5"), "x").is_err());
        assert!(cpp_int(&y("3000000000"), "x").is_err());
        assert!(cpp_u64(&y("-1"), "x").is_err());
        assert_eq!(cpp_u64(&y("9223372036"), "x"), Ok(9_223_372_036));
        assert_eq!(cpp_bool(&y("Yes"), "x"), Ok(true));
        assert_eq!(cpp_bool(&y("OFF"), "x"), Ok(false));
        assert!(cpp_bool(&y("1"), "x").is_err());
        assert_eq!(cpp_string(&y("~"), "x"), Ok("null".into()));
        assert!(cpp_string(&y("[a]"), "x").is_err());
        assert!(humble("- {}").expect_err("missing").contains("q[0].history is missing"));
        assert!(humble("history: 1").expect_err("map").contains("not a sequence"));
        assert_eq!(humble(""), Ok(()));
        assert_eq!(humble("[]"), Ok(()));
    }

    #[test]
    fn jazzy_reads_depth_only_for_keep_last() {
        let keep_all = INTS.replace("history: 1", "history: 2").replace("  depth: 5\n", "");
        assert_eq!(jazzy(&keep_all).0, Ok(()));
        assert!(humble(&keep_all).is_err());
    }
}
