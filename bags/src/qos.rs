//! QoS profiles as rosbag2 stores them: the `offered_qos_profiles` YAML of MCAP channel metadata
//! and of `metadata.yaml`.
//!
//! Writing uses the integer enums of bag versions up to 8, the one form every distro plays:
//! - Humble's player decodes each policy with `.as<int>()` outside any try block
//!   (ros2/rosbag2 branch `humble`, `rosbag2_transport/src/rosbag2_transport/qos.cpp`,
//!   `convert<Rosbag2QoS>::decode`, lines 85-88), so the policy names that Jazzy's recorder
//!   writes abort `ros2 bag play` there.
//! - Jazzy reads both: `convert<rclcpp::QoS>::decode` (branch `jazzy`,
//!   `rosbag2_storage/src/rosbag2_storage/qos.cpp`, lines 174-195) takes the integer form when
//!   `history` is an integer in `0..=3`, and the names otherwise.
//!
//! The text is `YAML::Dump` of the sequence as `serialize_rclcpp_qos_vector` gives it (block
//! style, two-space indent, no trailing newline). Reading takes both forms, with the names from
//! `rmw/src/qos_string_conversions.c`.

use saphyr::{LoadableYamlNode, Yaml};

/// `RMW_DURATION_INFINITE` as rosbag2 writes it (`rmw/include/rmw/time.h`).
pub const INFINITE: Duration = Duration { sec: 9_223_372_036, nsec: 854_775_807 };

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Duration {
    pub sec: u64,
    pub nsec: u64,
}

impl Duration {
    pub const ZERO: Duration = Duration { sec: 0, nsec: 0 };

    /// Neither "unspecified" (0) nor infinite.
    pub fn is_finite_nonzero(&self) -> bool {
        *self != INFINITE && *self != Self::ZERO
    }

    pub fn as_std(&self) -> std::time::Duration {
        std::time::Duration::new(self.sec, u32::try_from(self.nsec.min(999_999_999)).unwrap_or(0))
    }
}

macro_rules! policy {
    ($(#[$m:meta])* $name:ident { $($variant:ident = $int:literal, $text:literal;)* }) => {
        $(#[$m])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        pub enum $name { $($variant,)* }

        impl $name {
            /// The `rmw_qos_*_policy_t` value (what bags before version 9 stored).
            pub fn as_int(self) -> i64 {
                match self { $(Self::$variant => $int,)* }
            }
            pub fn from_int(v: i64) -> Option<Self> {
                match v { $($int => Some(Self::$variant),)* _ => None }
            }
            /// The `rmw_qos_*_policy_to_str` name (bag version 9).
            pub fn as_str(self) -> &'static str {
                match self { $(Self::$variant => $text,)* }
            }
            pub fn from_str_name(s: &str) -> Option<Self> {
                match s { $($text => Some(Self::$variant),)* _ => None }
            }
        }
    };
}

policy!(History {
    SystemDefault = 0, "system_default";
    KeepLast = 1, "keep_last";
    KeepAll = 2, "keep_all";
    Unknown = 3, "unknown";
});
policy!(Reliability {
    SystemDefault = 0, "system_default";
    Reliable = 1, "reliable";
    BestEffort = 2, "best_effort";
    Unknown = 3, "unknown";
    BestAvailable = 4, "best_available";
});
policy!(Durability {
    SystemDefault = 0, "system_default";
    TransientLocal = 1, "transient_local";
    Volatile = 2, "volatile";
    Unknown = 3, "unknown";
    BestAvailable = 4, "best_available";
});
policy!(Liveliness {
    SystemDefault = 0, "system_default";
    Automatic = 1, "automatic";
    ManualByTopic = 3, "manual_by_topic";
    Unknown = 4, "unknown";
    BestAvailable = 5, "best_available";
});

/// One `rmw_qos_profile_t`, field order as rosbag2 writes it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Qos {
    pub history: History,
    pub depth: u64,
    pub reliability: Reliability,
    pub durability: Durability,
    pub deadline: Duration,
    pub lifespan: Duration,
    pub liveliness: Liveliness,
    pub liveliness_lease_duration: Duration,
    pub avoid_ros_namespace_conventions: bool,
}

impl Qos {
    /// What a publisher offers, as rosbag2 records it from the graph: the time policies of
    /// an unset profile come back from the RMW as infinite.
    pub fn offered(
        history: History,
        depth: u64,
        reliability: Reliability,
        durability: Durability,
    ) -> Self {
        Self {
            history,
            depth,
            reliability,
            durability,
            deadline: INFINITE,
            lifespan: INFINITE,
            liveliness: Liveliness::Automatic,
            liveliness_lease_duration: INFINITE,
            avoid_ros_namespace_conventions: false,
        }
    }

    /// `rmw_qos_profile_sensor_data`: keep-last 5, best effort, volatile.
    pub fn sensor_data() -> Self {
        Self::offered(History::KeepLast, 5, Reliability::BestEffort, Durability::Volatile)
    }

    /// Reliable, volatile, keep-last `depth` (the node's cloud publishers).
    pub fn reliable(depth: u64) -> Self {
        Self::offered(History::KeepLast, depth, Reliability::Reliable, Durability::Volatile)
    }
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum QosError {
    #[error("offered_qos_profiles is not valid YAML: {0}")]
    Yaml(String),
    #[error("offered_qos_profiles is not a sequence of maps")]
    NotASequence,
    #[error("QoS profile {index}: field {field:?} is missing or has a bad value")]
    BadField { index: usize, field: &'static str },
}

fn dump_duration(out: &mut String, indent: &str, key: &str, d: Duration) {
    out.push_str(&format!(
        "{indent}{key}:\n{indent}  sec: {}\n{indent}  nsec: {}\n",
        d.sec, d.nsec
    ));
}

fn dump_profile(out: &mut String, q: &Qos, first: &str, indent: &str) {
    out.push_str(&format!("{first}history: {}\n", q.history.as_int()));
    out.push_str(&format!("{indent}depth: {}\n", q.depth));
    out.push_str(&format!("{indent}reliability: {}\n", q.reliability.as_int()));
    out.push_str(&format!("{indent}durability: {}\n", q.durability.as_int()));
    dump_duration(out, indent, "deadline", q.deadline);
    dump_duration(out, indent, "lifespan", q.lifespan);
    out.push_str(&format!("{indent}liveliness: {}\n", q.liveliness.as_int()));
    dump_duration(out, indent, "liveliness_lease_duration", q.liveliness_lease_duration);
    out.push_str(&format!(
        "{indent}avoid_ros_namespace_conventions: {}\n",
        q.avoid_ros_namespace_conventions
    ));
}

/// The `offered_qos_profiles` string of channel metadata and of `metadata.yaml`: `YAML::Dump`
/// of the profile sequence in the integer form (`[]` when empty).
pub fn to_yaml(profiles: &[Qos]) -> String {
    if profiles.is_empty() {
        return "[]".to_owned();
    }
    let mut out = String::new();
    for q in profiles {
        dump_profile(&mut out, q, "- ", "  ");
    }
    out.truncate(out.trim_end().len());
    out
}

fn int(y: &Yaml<'_>) -> Option<i64> {
    y.as_integer().or_else(|| y.as_str().and_then(|s| s.trim().parse().ok()))
}

fn policy<T>(
    y: Option<&Yaml<'_>>,
    from_int: fn(i64) -> Option<T>,
    from_str: fn(&str) -> Option<T>,
    unknown: T,
) -> Option<T> {
    let y = y?;
    if let Some(v) = y.as_integer() {
        return Some(from_int(v).unwrap_or(unknown));
    }
    let s = y.as_str()?;
    Some(from_str(&s.to_ascii_lowercase()).unwrap_or(unknown))
}

fn duration(y: Option<&Yaml<'_>>) -> Option<Duration> {
    let y = y?;
    let sec = u64::try_from(int(y.as_mapping_get("sec")?)?).ok()?;
    let nsec = u64::try_from(int(y.as_mapping_get("nsec")?)?).ok()?;
    Some(Duration { sec, nsec })
}

/// Parses one node (a sequence of profile maps), v8 integers or v9 names.
pub(crate) fn from_node(node: &Yaml<'_>) -> Result<Vec<Qos>, QosError> {
    if node.is_null() {
        return Ok(Vec::new());
    }
    let seq = node.as_sequence().ok_or(QosError::NotASequence)?;
    let mut out = Vec::with_capacity(seq.len());
    for (index, item) in seq.iter().enumerate() {
        if !item.is_mapping() {
            return Err(QosError::NotASequence);
        }
        let bad = |field| QosError::BadField { index, field };
        let get = |k: &str| item.as_mapping_get(k);
        let history =
            policy(get("history"), History::from_int, History::from_str_name, History::Unknown)
                .ok_or(bad("history"))?;
        let depth =
            get("depth").and_then(int).and_then(|d| u64::try_from(d).ok()).ok_or(bad("depth"))?;
        let reliability = policy(
            get("reliability"),
            Reliability::from_int,
            Reliability::from_str_name,
            Reliability::Unknown,
        )
        .ok_or(bad("reliability"))?;
        let durability = policy(
            get("durability"),
            Durability::from_int,
            Durability::from_str_name,
            Durability::Unknown,
        )
        .ok_or(bad("durability"))?;
        let liveliness = policy(
            get("liveliness"),
            Liveliness::from_int,
            Liveliness::from_str_name,
            Liveliness::Unknown,
        )
        .ok_or(bad("liveliness"))?;
        out.push(Qos {
            history,
            depth,
            reliability,
            durability,
            deadline: duration(get("deadline")).ok_or(bad("deadline"))?,
            lifespan: duration(get("lifespan")).ok_or(bad("lifespan"))?,
            liveliness,
            liveliness_lease_duration: duration(get("liveliness_lease_duration"))
                .ok_or(bad("liveliness_lease_duration"))?,
            avoid_ros_namespace_conventions: get("avoid_ros_namespace_conventions")
                .and_then(|y| y.as_bool())
                .ok_or(bad("avoid_ros_namespace_conventions"))?,
        });
    }
    Ok(out)
}

/// Parses an `offered_qos_profiles` string (empty string: no profiles, as rosbag2 reads it).
pub fn parse(text: &str) -> Result<Vec<Qos>, QosError> {
    if text.trim().is_empty() {
        return Ok(Vec::new());
    }
    let docs = Yaml::load_from_str(text).map_err(|e| QosError::Yaml(e.to_string()))?;
    match docs.first() {
        None => Ok(Vec::new()),
        Some(node) => from_node(node),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dump_matches_yaml_cpp_block_style() {
        let want = "- history: 1\n  depth: 5\n  reliability: 2\n  durability: 2\n  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n  liveliness: 1\n  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions: false";
        assert_eq!(to_yaml(&[Qos::sensor_data()]), want);
    }

    #[test]
    fn round_trip_and_v8_integers() {
        let qs = [Qos::sensor_data(), Qos::reliable(10)];
        assert_eq!(parse(&to_yaml(&qs)).expect("parse"), qs);
        let v8 = "- history: 1\n  depth: 5\n  reliability: 2\n  durability: 2\n  deadline:\n    sec: 0\n    nsec: 0\n  lifespan:\n    sec: 0\n    nsec: 0\n  liveliness: 1\n  liveliness_lease_duration:\n    sec: 0\n    nsec: 0\n  avoid_ros_namespace_conventions: false";
        let q = parse(v8).expect("v8");
        assert_eq!(q[0].reliability, Reliability::BestEffort);
        assert_eq!(q[0].deadline, Duration::ZERO);
        assert_eq!(parse("").expect("empty"), vec![]);
        assert_eq!(parse("[]").expect("empty seq"), vec![]);
        assert!(parse("- history: keep_last").is_err());
        assert!(parse("{a: [").is_err());
    }
}
