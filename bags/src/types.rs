//! The message types a bag of ours may carry, decoded by schema name.

use densepcr_msgs::RosMessage;
use densepcr_msgs::builtin_interfaces::Time;
use densepcr_msgs::cdr::{self, CdrError};
use densepcr_msgs::diagnostic_msgs::DiagnosticArray;
use densepcr_msgs::rosgraph_msgs::Clock;
use densepcr_msgs::schema::schema_text;
use densepcr_msgs::sensor_msgs::{CameraInfo, CompressedImage, Image, PointCloud2};
use densepcr_msgs::vision_msgs::{Detection2DArray, Detection3DArray};

/// A top-level type that can be a topic in our bags.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Kind {
    Image,
    CompressedImage,
    PointCloud2,
    CameraInfo,
    DiagnosticArray,
    Clock,
    Detection2DArray,
    Detection3DArray,
}

impl Kind {
    pub const ALL: [Kind; 8] = [
        Kind::Image,
        Kind::CompressedImage,
        Kind::PointCloud2,
        Kind::CameraInfo,
        Kind::DiagnosticArray,
        Kind::Clock,
        Kind::Detection2DArray,
        Kind::Detection3DArray,
    ];

    pub fn type_name(self) -> String {
        match self {
            Kind::Image => Image::type_name(),
            Kind::CompressedImage => CompressedImage::type_name(),
            Kind::PointCloud2 => PointCloud2::type_name(),
            Kind::CameraInfo => CameraInfo::type_name(),
            Kind::DiagnosticArray => DiagnosticArray::type_name(),
            Kind::Clock => Clock::type_name(),
            Kind::Detection2DArray => Detection2DArray::type_name(),
            Kind::Detection3DArray => Detection3DArray::type_name(),
        }
    }

    pub fn schema_text(self) -> String {
        match self {
            Kind::Image => schema_text::<Image>(),
            Kind::CompressedImage => schema_text::<CompressedImage>(),
            Kind::PointCloud2 => schema_text::<PointCloud2>(),
            Kind::CameraInfo => schema_text::<CameraInfo>(),
            Kind::DiagnosticArray => schema_text::<DiagnosticArray>(),
            Kind::Clock => schema_text::<Clock>(),
            Kind::Detection2DArray => schema_text::<Detection2DArray>(),
            Kind::Detection3DArray => schema_text::<Detection3DArray>(),
        }
    }

    /// The RIHS01 type description hash rosbag2 stores as `topic_type_hash` (Jazzy's
    /// `share/<pkg>/msg/<Type>.json`; for vision_msgs, which ships no such file on PyPI,
    /// rosbags' `hash_rihs01`; a test checks them all against the msgs fixtures).
    pub fn type_hash(self) -> &'static str {
        match self {
            Kind::Image => {
                "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47"
            }
            Kind::CompressedImage => {
                "RIHS01_15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a"
            }
            Kind::PointCloud2 => {
                "RIHS01_9198cabf7da3796ae6fe19c4cb3bdd3525492988c70522628af5daa124bae2b5"
            }
            Kind::CameraInfo => {
                "RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275"
            }
            Kind::DiagnosticArray => {
                "RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e"
            }
            Kind::Clock => {
                "RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564"
            }
            Kind::Detection2DArray => {
                "RIHS01_214274120007f4a683866481336b70310268cfa107aebe9d594a6acf75bda968"
            }
            Kind::Detection3DArray => {
                "RIHS01_793f5eab9595ac1c0da07873cc859db42eae51f0ee76056db8562515d830e018"
            }
        }
    }

    /// `sensor_msgs/msg/Image` (or `sensor_msgs/Image`, as ROS 1 style names appear) → kind.
    pub fn from_type_name(name: &str) -> Option<Kind> {
        let short = name.replace("/msg/", "/");
        Kind::ALL.into_iter().find(|k| k.type_name().replace("/msg/", "/") == short)
    }

    pub fn is_image(self) -> bool {
        matches!(self, Kind::Image | Kind::CompressedImage)
    }
}

/// A decoded message of one of our types.
// CameraInfo's fixed arrays make it the large variant; a payload is decoded, used and dropped
// one at a time, so boxing would only add an allocation per message.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum Payload {
    Image(Image),
    CompressedImage(CompressedImage),
    PointCloud2(PointCloud2),
    CameraInfo(CameraInfo),
    DiagnosticArray(DiagnosticArray),
    Clock(Clock),
    Detection2DArray(Detection2DArray),
    Detection3DArray(Detection3DArray),
}

impl Payload {
    /// Decodes CDR (with its encapsulation header) as `kind`, refusing messages over `max_bytes`.
    pub fn decode(kind: Kind, bytes: &[u8], max_bytes: usize) -> Result<Payload, CdrError> {
        Ok(match kind {
            Kind::Image => Payload::Image(cdr::decode_limited(bytes, max_bytes)?),
            Kind::CompressedImage => {
                Payload::CompressedImage(cdr::decode_limited(bytes, max_bytes)?)
            }
            Kind::PointCloud2 => Payload::PointCloud2(cdr::decode_limited(bytes, max_bytes)?),
            Kind::CameraInfo => Payload::CameraInfo(cdr::decode_limited(bytes, max_bytes)?),
            Kind::DiagnosticArray => {
                Payload::DiagnosticArray(cdr::decode_limited(bytes, max_bytes)?)
            }
            Kind::Clock => Payload::Clock(cdr::decode_limited(bytes, max_bytes)?),
            Kind::Detection2DArray => {
                Payload::Detection2DArray(cdr::decode_limited(bytes, max_bytes)?)
            }
            Kind::Detection3DArray => {
                Payload::Detection3DArray(cdr::decode_limited(bytes, max_bytes)?)
            }
        })
    }

    pub fn kind(&self) -> Kind {
        match self {
            Payload::Image(_) => Kind::Image,
            Payload::CompressedImage(_) => Kind::CompressedImage,
            Payload::PointCloud2(_) => Kind::PointCloud2,
            Payload::CameraInfo(_) => Kind::CameraInfo,
            Payload::DiagnosticArray(_) => Kind::DiagnosticArray,
            Payload::Clock(_) => Kind::Clock,
            Payload::Detection2DArray(_) => Kind::Detection2DArray,
            Payload::Detection3DArray(_) => Kind::Detection3DArray,
        }
    }

    pub fn encode(&self) -> Result<Vec<u8>, CdrError> {
        match self {
            Payload::Image(m) => cdr::encode(m),
            Payload::CompressedImage(m) => cdr::encode(m),
            Payload::PointCloud2(m) => cdr::encode(m),
            Payload::CameraInfo(m) => cdr::encode(m),
            Payload::DiagnosticArray(m) => cdr::encode(m),
            Payload::Clock(m) => cdr::encode(m),
            Payload::Detection2DArray(m) => cdr::encode(m),
            Payload::Detection3DArray(m) => cdr::encode(m),
        }
    }
}

/// A message type that may go into a bag: one of ours, with the stamp that becomes the MCAP
/// `publish_time` (rosbag2's `send_timestamp`).
pub trait BagMessage: RosMessage {
    const KIND: Kind;
    fn stamp(&self) -> Time;
    fn into_payload(self) -> Payload;
}

macro_rules! bag_message {
    ($ty:ident, |$m:ident| $stamp:expr) => {
        impl BagMessage for $ty {
            const KIND: Kind = Kind::$ty;
            fn stamp(&self) -> Time {
                let $m = self;
                $stamp
            }
            fn into_payload(self) -> Payload {
                Payload::$ty(self)
            }
        }
    };
}
bag_message!(Image, |m| m.header.stamp);
bag_message!(CompressedImage, |m| m.header.stamp);
bag_message!(PointCloud2, |m| m.header.stamp);
bag_message!(CameraInfo, |m| m.header.stamp);
bag_message!(DiagnosticArray, |m| m.header.stamp);
bag_message!(Clock, |m| m.clock);
bag_message!(Detection2DArray, |m| m.header.stamp);
bag_message!(Detection3DArray, |m| m.header.stamp);

/// Nanoseconds of a stamp as an MCAP timestamp (stamps before the epoch clamp to 0).
pub fn stamp_nanos(t: Time) -> u64 {
    u64::try_from(t.as_nanos()).unwrap_or(0)
}
