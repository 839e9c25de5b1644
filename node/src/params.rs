//! The node's parameters: one typed struct, defaults in one place, parsed from the values that
//! `--params-file` and `-p name:=value` give and validated before the node starts.
//!
//! A few parameters can change at runtime (`ros2 param set`): those the inference thread reads
//! per frame. The others decide what the node opens at start and are read-only; setting them
//! answers with a reason instead of silently doing nothing.

use std::path::PathBuf;

use densepcr_msgs::preprocess::Crop;
use densepcr_msgs::sensor_msgs::RegionOfInterest;
use ros2_client::ParameterValue;

use crate::camera::{CloudFrameMode, SizePrior};
use crate::pipeline::Transform;

/// `image_transport`: which input topic the node subscribes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Transport {
    /// `image` (`sensor_msgs/Image`).
    #[default]
    Raw,
    /// `image/compressed` (`sensor_msgs/CompressedImage`, JPEG or PNG).
    Compressed,
}

/// `input`: what in each image becomes an object.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum InputMode {
    /// The centred square (or `roi` when it is set, as before this parameter existed).
    #[default]
    Centre,
    /// The `roi` parameter's region (required).
    Roi,
    /// Every chosen box of the `detections` topic's `Detection2DArray` paired with the image.
    Detections,
}

impl InputMode {
    pub fn as_str(self) -> &'static str {
        match self {
            InputMode::Centre => "centre",
            InputMode::Roi => "roi",
            InputMode::Detections => "detections",
        }
    }
}

/// `image_reliability`: QoS reliability of the image subscription.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ImageReliability {
    /// Matches both best-effort and reliable cameras (sensor-data QoS).
    #[default]
    BestEffort,
    /// Only for cameras that publish reliable and where every frame matters.
    Reliable,
}

#[derive(Debug, Clone, PartialEq)]
pub struct NodeParams {
    /// Model file; empty: the shipped model.
    pub checkpoint: String,
    pub image_transport: Transport,
    pub image_reliability: ImageReliability,
    /// `frame_id` of the clouds; empty: the input image's.
    pub frame_id: String,
    /// Point counts of the levels to publish (any subset of the model's levels).
    pub levels: Vec<usize>,
    /// Which part of the image holds the object: empty (centre square) or `[x, y, w, h]`.
    pub roi: Option<RegionOfInterest>,
    /// Row-major 3×4 `[R | t]` from the model's object frame to the published one; empty: none.
    pub transform: Option<Transform>,
    pub iceoryx2: bool,
    pub iceoryx2_prefix: String,
    /// MCAP file the node records its inputs and outputs into; empty: no recording.
    pub record: String,
    /// Rerun target: `spawn`, `connect[=ADDR]`, `save:PATH`; empty: off.
    pub rerun: String,
    /// Skip inference while nothing consumes the output.
    pub lazy: bool,
    pub diagnostics_period_secs: f64,
    /// Largest accepted width × height of an input image.
    pub max_pixels: u64,
    /// Largest accepted image payload (`data`), bytes: bigger messages are rejected unread.
    pub max_message_bytes: u64,
    /// Uncompressed size at which the recorder closes a chunk (what a crash can lose), bytes.
    pub record_chunk_bytes: u64,
    pub input: InputMode,
    /// How detections are chosen and cropped (`detection_margin`, `max_detections`,
    /// `min_detection_size`, `detection_classes`).
    pub detections: crate::detections::DetectionSettings,
    /// `sync_slop`: largest stamp difference of an image and its detections, seconds (0: equal).
    pub sync_slop_secs: f64,
    /// `sync_queue`: messages per input kept waiting for their partner.
    pub sync_queue: usize,
    /// `cloud_frame`: the clouds in the network's object frame, or placed in the camera's.
    pub cloud_frame: CloudFrameMode,
    /// `object_size` and `object_sizes`: the size prior of `cloud_frame:=camera` without depth.
    pub sizes: SizePrior,
}

impl Default for NodeParams {
    fn default() -> Self {
        Self {
            checkpoint: String::new(),
            image_transport: Transport::Raw,
            image_reliability: ImageReliability::BestEffort,
            frame_id: String::new(),
            levels: vec![1024, 4096, 16384],
            roi: None,
            transform: None,
            iceoryx2: true,
            iceoryx2_prefix: "densepcr".into(),
            record: String::new(),
            rerun: String::new(),
            lazy: true,
            diagnostics_period_secs: 1.0,
            max_pixels: densepcr_msgs::pixels::DEFAULT_MAX_PIXELS,
            max_message_bytes: densepcr_msgs::cdr::DEFAULT_MAX_MESSAGE_BYTES as u64,
            record_chunk_bytes: densepcr_bags::WriterOptions::default().chunk_size,
            input: InputMode::Centre,
            detections: crate::detections::DetectionSettings::default(),
            sync_slop_secs: 0.0,
            sync_queue: 10,
            cloud_frame: CloudFrameMode::Object,
            sizes: SizePrior::default(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ParamError {
    #[error("unknown parameter {0:?} (known: {known})", known = NAMES.join(", "))]
    Unknown(String),
    #[error("parameter {name}: expected {expected}, got {got}")]
    Type { name: String, expected: &'static str, got: String },
    #[error("parameter {name}: {reason}")]
    Invalid { name: String, reason: String },
    #[error("parameter {0} is read-only while the node runs (restart the node to change it)")]
    ReadOnly(String),
}

/// Every parameter the node declares (besides `use_sim_time`, which ros2-client owns).
pub const NAMES: [&str; 26] = [
    "checkpoint",
    "image_transport",
    "image_reliability",
    "frame_id",
    "levels",
    "roi",
    "transform",
    "iceoryx2",
    "iceoryx2_prefix",
    "record",
    "rerun",
    "lazy",
    "diagnostics_period",
    "max_pixels",
    "max_message_bytes",
    "record_chunk_bytes",
    "input",
    "detection_margin",
    "max_detections",
    "min_detection_size",
    "detection_classes",
    "sync_slop",
    "sync_queue",
    "cloud_frame",
    "object_size",
    "object_sizes",
];

/// Those `ros2 param set` may change while the node runs.
pub const DYNAMIC: [&str; 11] = [
    "frame_id",
    "levels",
    "roi",
    "transform",
    "lazy",
    "detection_margin",
    "max_detections",
    "min_detection_size",
    "detection_classes",
    "object_size",
    "object_sizes",
];

fn describe(v: &ParameterValue) -> String {
    match v {
        ParameterValue::NotSet => "not set".into(),
        ParameterValue::Boolean(b) => format!("bool {b}"),
        ParameterValue::Integer(i) => format!("integer {i}"),
        ParameterValue::Double(d) => format!("double {d}"),
        ParameterValue::String(s) => format!("string {s:?}"),
        ParameterValue::ByteArray(a) => format!("byte array of {}", a.len()),
        ParameterValue::BooleanArray(a) => format!("bool array {a:?}"),
        ParameterValue::IntegerArray(a) => format!("integer array {a:?}"),
        ParameterValue::DoubleArray(a) => format!("double array {a:?}"),
        ParameterValue::StringArray(a) => format!("string array {a:?}"),
    }
}

fn type_err(name: &str, expected: &'static str, got: &ParameterValue) -> ParamError {
    ParamError::Type { name: name.into(), expected, got: describe(got) }
}

fn invalid(name: &str, reason: impl Into<String>) -> ParamError {
    ParamError::Invalid { name: name.into(), reason: reason.into() }
}

fn string(name: &str, v: &ParameterValue) -> Result<String, ParamError> {
    match v {
        ParameterValue::String(s) => Ok(s.clone()),
        other => Err(type_err(name, "a string", other)),
    }
}

fn boolean(name: &str, v: &ParameterValue) -> Result<bool, ParamError> {
    match v {
        ParameterValue::Boolean(b) => Ok(*b),
        other => Err(type_err(name, "a bool", other)),
    }
}

/// Integer arrays; an empty YAML list `[]` may arrive as any array type.
fn integers(name: &str, v: &ParameterValue) -> Result<Vec<i64>, ParamError> {
    match v {
        ParameterValue::IntegerArray(a) => Ok(a.clone()),
        ParameterValue::Integer(i) => Ok(vec![*i]),
        ParameterValue::DoubleArray(a) if a.is_empty() => Ok(Vec::new()),
        ParameterValue::StringArray(a) if a.is_empty() => Ok(Vec::new()),
        ParameterValue::BooleanArray(a) if a.is_empty() => Ok(Vec::new()),
        other => Err(type_err(name, "an integer array", other)),
    }
}

fn double(name: &str, v: &ParameterValue, unit: &'static str) -> Result<f64, ParamError> {
    match v {
        ParameterValue::Double(d) => Ok(*d),
        ParameterValue::Integer(i) => Ok(*i as f64),
        other => Err(type_err(name, unit, other)),
    }
}

fn strings(name: &str, v: &ParameterValue) -> Result<Vec<String>, ParamError> {
    match v {
        ParameterValue::StringArray(a) => Ok(a.clone()),
        ParameterValue::String(s) => Ok(vec![s.clone()]),
        ParameterValue::IntegerArray(a) if a.is_empty() => Ok(Vec::new()),
        ParameterValue::DoubleArray(a) if a.is_empty() => Ok(Vec::new()),
        ParameterValue::BooleanArray(a) if a.is_empty() => Ok(Vec::new()),
        other => Err(type_err(name, "a string array", other)),
    }
}

fn doubles(name: &str, v: &ParameterValue) -> Result<Vec<f64>, ParamError> {
    match v {
        ParameterValue::DoubleArray(a) => Ok(a.clone()),
        // `[1, 0, 0, 0, ...]` in YAML is an integer array; accept it for a transform.
        ParameterValue::IntegerArray(a) => Ok(a.iter().map(|&i| i as f64).collect()),
        ParameterValue::StringArray(a) if a.is_empty() => Ok(Vec::new()),
        ParameterValue::BooleanArray(a) if a.is_empty() => Ok(Vec::new()),
        other => Err(type_err(name, "a double array", other)),
    }
}

impl NodeParams {
    /// Defaults overridden by `values` (in order; later wins). Unknown names are errors, since a
    /// misspelt parameter that is silently ignored is the hardest bug to find on a robot.
    pub fn from_values<'a>(
        values: impl IntoIterator<Item = &'a (String, ParameterValue)>,
    ) -> Result<Self, ParamError> {
        let mut p = Self::default();
        for (name, value) in values {
            if name == "use_sim_time" {
                continue;
            }
            p.apply(name, value)?;
        }
        p.check()?;
        Ok(p)
    }

    /// What no single value can show: combinations.
    fn check(&self) -> Result<(), ParamError> {
        if self.input == InputMode::Roi && self.roi.is_none() {
            return Err(invalid("input", "input:=roi needs the roi parameter ([x, y, w, h])"));
        }
        Ok(())
    }

    /// Sets one parameter, validating it.
    pub fn apply(&mut self, name: &str, v: &ParameterValue) -> Result<(), ParamError> {
        match name {
            "checkpoint" => self.checkpoint = string(name, v)?,
            "image_transport" => {
                self.image_transport = match string(name, v)?.as_str() {
                    "raw" => Transport::Raw,
                    "compressed" => Transport::Compressed,
                    s => return Err(invalid(name, format!("{s:?} is not raw or compressed"))),
                }
            }
            "image_reliability" => {
                self.image_reliability = match string(name, v)?.as_str() {
                    "best_effort" => ImageReliability::BestEffort,
                    "reliable" => ImageReliability::Reliable,
                    s => {
                        return Err(invalid(name, format!("{s:?} is not best_effort or reliable")));
                    }
                }
            }
            "frame_id" => self.frame_id = string(name, v)?,
            "levels" => {
                let l = integers(name, v)?;
                if l.is_empty() {
                    return Err(invalid(name, "publish at least one level"));
                }
                let mut out = Vec::with_capacity(l.len());
                for n in l {
                    let n = usize::try_from(n)
                        .map_err(|_| invalid(name, format!("{n} is not a point count")))?;
                    if !out.contains(&n) {
                        out.push(n);
                    }
                }
                out.sort_unstable();
                self.levels = out;
            }
            "roi" => {
                let r = integers(name, v)?;
                self.roi = match r.as_slice() {
                    [] => None,
                    &[x, y, w, h] => {
                        let c = |k: &str, n: i64| {
                            u32::try_from(n)
                                .map_err(|_| invalid(name, format!("{k} = {n} is out of range")))
                        };
                        let roi = RegionOfInterest {
                            x_offset: c("x", x)?,
                            y_offset: c("y", y)?,
                            width: c("width", w)?,
                            height: c("height", h)?,
                            do_rectify: false,
                        };
                        if roi.width == 0 || roi.height == 0 {
                            return Err(invalid(
                                name,
                                "width and height must be positive ([] means the centre square)",
                            ));
                        }
                        Some(roi)
                    }
                    _ => {
                        return Err(invalid(
                            name,
                            format!("expected [] or [x, y, width, height], got {} values", r.len()),
                        ));
                    }
                }
            }
            "transform" => {
                let t = doubles(name, v)?;
                self.transform = match t.len() {
                    0 => None,
                    12 => {
                        if t.iter().any(|x| !x.is_finite()) {
                            return Err(invalid(name, "values must be finite"));
                        }
                        let mut m = [[0f32; 4]; 3];
                        for (i, x) in t.iter().enumerate() {
                            m[i / 4][i % 4] = *x as f32;
                        }
                        Some(m)
                    }
                    n => {
                        return Err(invalid(
                            name,
                            format!("expected [] or 12 values (row-major 3×4 [R|t]), got {n}"),
                        ));
                    }
                }
            }
            "iceoryx2" => self.iceoryx2 = boolean(name, v)?,
            "iceoryx2_prefix" => {
                let s = string(name, v)?;
                if s.is_empty() || s.starts_with('/') {
                    return Err(invalid(
                        name,
                        format!("{s:?}: use a non-empty relative name such as densepcr"),
                    ));
                }
                self.iceoryx2_prefix = s;
            }
            "record" => self.record = string(name, v)?,
            "rerun" => self.rerun = string(name, v)?,
            "lazy" => self.lazy = boolean(name, v)?,
            "diagnostics_period" => {
                let d = match v {
                    ParameterValue::Double(d) => *d,
                    ParameterValue::Integer(i) => *i as f64,
                    other => return Err(type_err(name, "a double (seconds)", other)),
                };
                if !(d.is_finite() && (0.01..=3600.0).contains(&d)) {
                    return Err(invalid(name, format!("{d} s is outside 0.01..3600")));
                }
                self.diagnostics_period_secs = d;
            }
            "max_pixels" => {
                let n = match v {
                    ParameterValue::Integer(i) => *i,
                    other => return Err(type_err(name, "an integer", other)),
                };
                self.max_pixels = u64::try_from(n)
                    .ok()
                    .filter(|&n| n > 0)
                    .ok_or_else(|| invalid(name, format!("{n} must be positive")))?;
            }
            "max_message_bytes" | "record_chunk_bytes" => {
                let n = match v {
                    ParameterValue::Integer(i) => *i,
                    other => return Err(type_err(name, "an integer (bytes)", other)),
                };
                let (lo, hi) = (4096, 4 << 30);
                let n = u64::try_from(n)
                    .ok()
                    .filter(|n| (lo..=hi).contains(n))
                    .ok_or_else(|| invalid(name, format!("{n} bytes is outside {lo}..{hi}")))?;
                if name == "max_message_bytes" {
                    self.max_message_bytes = n;
                } else {
                    self.record_chunk_bytes = n;
                }
            }
            "input" => {
                self.input = match string(name, v)?.as_str() {
                    "centre" | "center" => InputMode::Centre,
                    "roi" => InputMode::Roi,
                    "detections" => InputMode::Detections,
                    s => {
                        return Err(invalid(
                            name,
                            format!("{s:?} is not centre, roi or detections"),
                        ));
                    }
                }
            }
            "detection_margin" => {
                let m = double(name, v, "a double (fraction of the box side)")?;
                if !(m.is_finite() && (0.0..=2.0).contains(&m)) {
                    return Err(invalid(name, format!("{m} is outside 0..2")));
                }
                self.detections.margin = m;
            }
            "max_detections" => {
                let n = match v {
                    ParameterValue::Integer(i) => *i,
                    other => return Err(type_err(name, "an integer", other)),
                };
                self.detections.max_detections = usize::try_from(n)
                    .ok()
                    .filter(|n| (1..=64).contains(n))
                    .ok_or_else(|| invalid(name, format!("{n} is outside 1..64")))?;
            }
            "min_detection_size" => {
                let m = double(name, v, "a double (pixels)")?;
                if !(m.is_finite() && m >= 0.0) {
                    return Err(invalid(name, format!("{m} must be ≥ 0 pixels")));
                }
                self.detections.min_size = m;
            }
            "detection_classes" => self.detections.classes = strings(name, v)?,
            "sync_slop" => {
                let d = double(name, v, "a double (seconds)")?;
                if !(d.is_finite() && (0.0..=10.0).contains(&d)) {
                    return Err(invalid(name, format!("{d} s is outside 0..10")));
                }
                self.sync_slop_secs = d;
            }
            "sync_queue" => {
                let n = match v {
                    ParameterValue::Integer(i) => *i,
                    other => return Err(type_err(name, "an integer", other)),
                };
                self.sync_queue = usize::try_from(n)
                    .ok()
                    .filter(|n| (1..=1000).contains(n))
                    .ok_or_else(|| invalid(name, format!("{n} is outside 1..1000")))?;
            }
            "cloud_frame" => {
                let v = string(name, v)?;
                self.cloud_frame = CloudFrameMode::parse(&v)
                    .ok_or_else(|| invalid(name, format!("{v:?} is not object or camera")))?;
            }
            "object_size" => {
                let m = double(name, v, "a double (metres)")?;
                if !(m.is_finite() && (0.0..=100.0).contains(&m)) {
                    return Err(invalid(name, format!("{m} m is outside 0..100 (0: no prior)")));
                }
                self.sizes.default = m;
            }
            "object_sizes" => {
                self.sizes.by_class =
                    SizePrior::parse_classes(&strings(name, v)?).map_err(|e| invalid(name, e))?;
            }
            other => return Err(ParamError::Unknown(other.into())),
        }
        Ok(())
    }

    /// A runtime change (`ros2 param set`): dynamic parameters only.
    pub fn apply_runtime(&mut self, name: &str, v: &ParameterValue) -> Result<(), ParamError> {
        if NAMES.contains(&name) && !DYNAMIC.contains(&name) {
            // Setting a read-only parameter to the value it has is no change (declaring the
            // parameters at start goes through the same validator).
            if self.declarations().iter().any(|(n, cur)| *n == name && cur == v) {
                return Ok(());
            }
            return Err(ParamError::ReadOnly(name.into()));
        }
        let mut next = self.clone();
        next.apply(name, v)?;
        next.check()?;
        *self = next;
        Ok(())
    }

    /// What the node's start fixed for a runtime change (`self`, validated) from the
    /// parameters it started with: with iceoryx2 on in `input:=detections`, each subscriber's
    /// queue holds two frames of the start's `max_detections` objects, so a raise above it is
    /// refused instead of letting a slow consumer lose samples.
    pub fn check_against_start(&self, start: &NodeParams) -> Result<(), ParamError> {
        let cap = start.detections.max_detections;
        if start.iceoryx2
            && start.input == InputMode::Detections
            && self.detections.max_detections > cap
        {
            return Err(invalid(
                "max_detections",
                format!(
                    "{} is above {cap}, its value at start: the iceoryx2 queues are sized for \
                     {cap} objects a frame (restart with the larger value, or lower it)",
                    self.detections.max_detections
                ),
            ));
        }
        Ok(())
    }

    /// The crop of the single-object modes (`centre`, `roi`).
    pub fn crop(&self) -> Crop {
        self.roi.map_or(Crop::CentreSquare, Crop::Roi)
    }

    /// Sets what the pipeline publishes from these parameters (`levels`, `transform`), checked
    /// against the model's levels; the live node, `replay`, `demo` and `infer` all do this.
    pub fn configure(&self, pipeline: &mut crate::pipeline::Pipeline) -> Result<(), ParamError> {
        let publish = self.level_indices(&pipeline.level_sizes())?;
        pipeline.set_levels(&publish);
        pipeline.set_transform(self.transform);
        Ok(())
    }

    /// The checkpoint path, if one was given.
    pub fn checkpoint_path(&self) -> Option<PathBuf> {
        (!self.checkpoint.is_empty()).then(|| PathBuf::from(&self.checkpoint))
    }

    /// Indices of the model levels to publish, checked against the model's level sizes.
    pub fn level_indices(&self, model_levels: &[usize]) -> Result<Vec<usize>, ParamError> {
        self.levels
            .iter()
            .map(|n| {
                model_levels.iter().position(|m| m == n).ok_or_else(|| {
                    invalid(
                        "levels",
                        format!("{n} is not a level of this model ({model_levels:?})"),
                    )
                })
            })
            .collect()
    }

    /// The values to declare, as ros2-client takes them (so `ros2 param get` shows what runs).
    pub fn declarations(&self) -> Vec<(&'static str, ParameterValue)> {
        use ParameterValue as V;
        let ints = |v: &[usize]| V::IntegerArray(v.iter().map(|&n| n as i64).collect());
        vec![
            ("checkpoint", V::String(self.checkpoint.clone())),
            (
                "image_transport",
                V::String(
                    match self.image_transport {
                        Transport::Raw => "raw",
                        Transport::Compressed => "compressed",
                    }
                    .into(),
                ),
            ),
            (
                "image_reliability",
                V::String(
                    match self.image_reliability {
                        ImageReliability::BestEffort => "best_effort",
                        ImageReliability::Reliable => "reliable",
                    }
                    .into(),
                ),
            ),
            ("frame_id", V::String(self.frame_id.clone())),
            ("levels", ints(&self.levels)),
            (
                "roi",
                V::IntegerArray(self.roi.map_or_else(Vec::new, |r| {
                    vec![r.x_offset.into(), r.y_offset.into(), r.width.into(), r.height.into()]
                })),
            ),
            (
                "transform",
                V::DoubleArray(self.transform.map_or_else(Vec::new, |t| {
                    t.iter().flatten().map(|&x| f64::from(x)).collect()
                })),
            ),
            ("iceoryx2", V::Boolean(self.iceoryx2)),
            ("iceoryx2_prefix", V::String(self.iceoryx2_prefix.clone())),
            ("record", V::String(self.record.clone())),
            ("rerun", V::String(self.rerun.clone())),
            ("lazy", V::Boolean(self.lazy)),
            ("diagnostics_period", V::Double(self.diagnostics_period_secs)),
            ("max_pixels", V::Integer(i64::try_from(self.max_pixels).unwrap_or(i64::MAX))),
            (
                "max_message_bytes",
                V::Integer(i64::try_from(self.max_message_bytes).unwrap_or(i64::MAX)),
            ),
            (
                "record_chunk_bytes",
                V::Integer(i64::try_from(self.record_chunk_bytes).unwrap_or(i64::MAX)),
            ),
            ("input", V::String(self.input.as_str().into())),
            ("detection_margin", V::Double(self.detections.margin)),
            ("max_detections", V::Integer(self.detections.max_detections as i64)),
            ("min_detection_size", V::Double(self.detections.min_size)),
            ("detection_classes", V::StringArray(self.detections.classes.clone())),
            ("sync_slop", V::Double(self.sync_slop_secs)),
            ("sync_queue", V::Integer(self.sync_queue as i64)),
            ("cloud_frame", V::String(self.cloud_frame.as_str().into())),
            ("object_size", V::Double(self.sizes.default)),
            (
                "object_sizes",
                V::StringArray(
                    self.sizes.by_class.iter().map(|(c, m)| format!("{c}={m}")).collect(),
                ),
            ),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ParameterValue as V;

    fn set(pairs: &[(&str, V)]) -> Result<NodeParams, ParamError> {
        let v: Vec<(String, V)> = pairs.iter().map(|(k, v)| ((*k).to_owned(), v.clone())).collect();
        NodeParams::from_values(&v)
    }

    #[test]
    fn defaults_declare_every_name_and_round_trip() {
        let d = NodeParams::default();
        let decl = d.declarations();
        let names: Vec<&str> = decl.iter().map(|x| x.0).collect();
        assert_eq!(names, NAMES);
        let back: Vec<(String, V)> = decl.into_iter().map(|(k, v)| (k.to_owned(), v)).collect();
        assert_eq!(NodeParams::from_values(&back).expect("defaults parse"), d);
    }

    #[test]
    fn typed_values_apply() {
        let p = set(&[
            ("image_transport", V::String("compressed".into())),
            ("image_reliability", V::String("reliable".into())),
            ("levels", V::IntegerArray(vec![16384, 1024, 1024])),
            ("roi", V::IntegerArray(vec![10, 20, 100, 50])),
            ("transform", V::IntegerArray(vec![1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 2])),
            ("iceoryx2", V::Boolean(false)),
            ("diagnostics_period", V::Integer(2)),
            ("use_sim_time", V::Boolean(true)),
        ])
        .expect("valid");
        assert_eq!(p.image_transport, Transport::Compressed);
        assert_eq!(p.image_reliability, ImageReliability::Reliable);
        assert_eq!(p.levels, vec![1024, 16384]);
        assert_eq!(p.roi.map(|r| (r.x_offset, r.width)), Some((10, 100)));
        assert_eq!(p.transform.map(|t| t[2][3]), Some(2.0));
        assert!(!p.iceoryx2);
        assert_eq!(p.diagnostics_period_secs, 2.0);
        assert_eq!(p.level_indices(&[1024, 4096, 16384]).expect("levels"), vec![0, 2]);
    }

    #[test]
    fn bad_values_name_the_parameter_and_the_problem() {
        let cases: Vec<(&str, V, &str)> = vec![
            ("imgae_transport", V::String("raw".into()), "unknown parameter \"imgae_transport\""),
            ("image_transport", V::String("theora".into()), "not raw or compressed"),
            ("image_transport", V::Integer(1), "expected a string, got integer 1"),
            ("levels", V::IntegerArray(vec![]), "at least one level"),
            ("levels", V::IntegerArray(vec![-3]), "-3 is not a point count"),
            ("roi", V::IntegerArray(vec![1, 2, 3]), "got 3 values"),
            ("roi", V::IntegerArray(vec![0, 0, 0, 10]), "must be positive"),
            ("transform", V::DoubleArray(vec![1.0; 9]), "got 9"),
            ("transform", V::DoubleArray([f64::NAN; 12].to_vec()), "finite"),
            ("diagnostics_period", V::Double(0.0), "outside"),
            ("iceoryx2_prefix", V::String("/abs".into()), "relative"),
            ("max_pixels", V::Integer(0), "positive"),
            ("max_message_bytes", V::Integer(100), "outside 4096.."),
            ("record_chunk_bytes", V::Double(1e6), "expected an integer"),
            ("lazy", V::String("yes".into()), "expected a bool"),
        ];
        for (name, value, want) in cases {
            let err = set(&[(name, value.clone())]).expect_err(name).to_string();
            assert!(err.contains(want), "{name} = {value:?}: {err:?} lacks {want:?}");
        }
        let p = set(&[("levels", V::IntegerArray(vec![2048]))]).expect("parses");
        assert!(
            p.level_indices(&[1024, 4096, 16384])
                .expect_err("not a level")
                .to_string()
                .contains("2048 is not a level")
        );
    }

    #[test]
    fn only_dynamic_parameters_change_at_runtime() {
        let mut p = NodeParams::default();
        p.apply_runtime("frame_id", &V::String("object".into())).expect("dynamic");
        assert_eq!(p.frame_id, "object");
        p.apply_runtime("checkpoint", &V::String(String::new())).expect("unchanged value");
        let e = p.apply_runtime("checkpoint", &V::String("x".into())).expect_err("read-only");
        assert!(matches!(e, ParamError::ReadOnly(_)), "{e}");
        assert!(matches!(p.apply_runtime("nope", &V::Boolean(true)), Err(ParamError::Unknown(_))));
    }

    #[test]
    fn input_modes_and_detection_parameters() {
        let p = set(&[
            ("input", V::String("detections".into())),
            ("detection_margin", V::Double(0.25)),
            ("max_detections", V::Integer(3)),
            ("min_detection_size", V::Integer(12)),
            ("detection_classes", V::StringArray(vec!["chair".into(), "56".into()])),
            ("sync_slop", V::Double(0.02)),
            ("sync_queue", V::Integer(30)),
        ])
        .expect("valid");
        assert_eq!(p.input, InputMode::Detections);
        assert_eq!(p.detections.margin, 0.25);
        assert_eq!(p.detections.max_detections, 3);
        assert_eq!(p.detections.min_size, 12.0);
        assert_eq!(p.detections.classes, ["chair", "56"]);
        assert_eq!((p.sync_slop_secs, p.sync_queue), (0.02, 30));
        // The declarations give the same parameters back.
        let back: Vec<(String, V)> =
            p.declarations().into_iter().map(|(k, v)| (k.to_owned(), v)).collect();
        assert_eq!(NodeParams::from_values(&back).expect("round trip"), p);

        let e = set(&[("input", V::String("roi".into()))]).expect_err("roi needed").to_string();
        assert!(e.contains("needs the roi parameter"), "{e}");
        let roi = V::IntegerArray(vec![1, 2, 30, 40]);
        let mut r = set(&[("input", V::String("roi".into())), ("roi", roi)]).expect("valid");
        assert_eq!(r.input, InputMode::Roi);
        // Clearing the roi at runtime would leave input:=roi without one: refused, unchanged.
        assert!(r.apply_runtime("roi", &V::IntegerArray(vec![])).is_err());
        assert!(r.roi.is_some());
        for (name, value, want) in [
            ("input", V::String("boxes".into()), "not centre, roi or detections"),
            ("detection_margin", V::Double(-0.1), "outside 0..2"),
            ("max_detections", V::Integer(0), "outside 1..64"),
            ("min_detection_size", V::Double(f64::NAN), "≥ 0"),
            ("detection_classes", V::Integer(3), "a string array"),
            ("sync_slop", V::Double(11.0), "outside 0..10"),
            ("sync_queue", V::Integer(0), "outside 1..1000"),
        ] {
            let err = set(&[(name, value.clone())]).expect_err(name).to_string();
            assert!(err.contains(want), "{name} = {value:?}: {err:?} lacks {want:?}");
        }
        // The choice of detections changes at runtime; the mode and the pairing do not.
        let mut d = NodeParams::default();
        d.apply_runtime("max_detections", &V::Integer(2)).expect("dynamic");
        assert_eq!(d.detections.max_detections, 2);
        for name in ["input", "sync_slop", "sync_queue"] {
            let v = if name == "input" { V::String("detections".into()) } else { V::Integer(5) };
            assert!(matches!(d.apply_runtime(name, &v), Err(ParamError::ReadOnly(_))), "{name}");
        }
    }

    #[test]
    fn max_detections_rises_above_its_start_only_without_iceoryx2_queues() {
        let start = set(&[
            ("input", V::String("detections".into())),
            ("max_detections", V::Integer(4)),
            ("iceoryx2", V::Boolean(true)),
        ])
        .expect("start");
        let raised = |start: &NodeParams, n: i64| {
            let mut next = start.clone();
            next.apply_runtime("max_detections", &V::Integer(n)).expect("valid on its own");
            next.check_against_start(start)
        };
        assert!(raised(&start, 3).is_ok(), "lowering is fine");
        assert!(raised(&start, 4).is_ok(), "the start value is fine");
        let err = raised(&start, 5).expect_err("above the queues' size").to_string();
        assert!(err.contains("above 4, its value at start"), "{err}");
        // Without iceoryx2, or outside the detections mode, nothing was sized by it.
        let mut no_shm = start.clone();
        no_shm.iceoryx2 = false;
        assert!(raised(&no_shm, 64).is_ok());
        let mut centre = start.clone();
        centre.input = InputMode::Centre;
        assert!(raised(&centre, 64).is_ok());
    }
}
