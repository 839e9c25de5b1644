//! The camera side of `cloud_frame:=camera`: the latest `CameraInfo`, recent aligned depth
//! images, and per frame what [`crate::placement`] needs for each object (the camera, the
//! object's box, and the distance source). The live node and `replay` share it.

use std::collections::{BTreeMap, VecDeque};

use densepcr_msgs::sensor_msgs::{CameraInfo, Image};

use crate::diagnostics::PlacementStats;
use crate::pipeline::Frame;
use crate::placement::{CameraInfoError, Distance, Pinhole, median_depth};

/// `cloud_frame`: where the clouds go out.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum CloudFrameMode {
    /// The network's own frame (centred, unit longest side), `frame_id` as the node sets it.
    #[default]
    Object,
    /// Placed in the image's optical frame, in metres, `frame_id` the image's.
    Camera,
}

impl CloudFrameMode {
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "object" => Some(Self::Object),
            "camera" => Some(Self::Camera),
            _ => None,
        }
    }
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Object => "object",
            Self::Camera => "camera",
        }
    }
}

/// How sizes are assumed when there is no depth: `object_size`, and `object_sizes` per class.
#[derive(Debug, Clone, PartialEq)]
pub struct SizePrior {
    /// Metres; 0 turns the prior off.
    pub default: f64,
    /// Detection class id → metres.
    pub by_class: BTreeMap<String, f64>,
}

impl Default for SizePrior {
    fn default() -> Self {
        Self { default: 0.5, by_class: BTreeMap::new() }
    }
}

impl SizePrior {
    /// The prior for an object of `class` (a detection's best class id), if any.
    pub fn for_class(&self, class: Option<&str>) -> Option<f64> {
        let m = class.and_then(|c| self.by_class.get(c)).copied().unwrap_or(self.default);
        (m > 0.0 && m.is_finite()).then_some(m)
    }

    /// Parses `object_sizes` entries, each `CLASS=METRES`.
    pub fn parse_classes(entries: &[String]) -> Result<BTreeMap<String, f64>, String> {
        let mut out = BTreeMap::new();
        for e in entries {
            let (c, m) = e
                .split_once('=')
                .ok_or_else(|| format!("object_sizes entry {e:?} is not CLASS=METRES"))?;
            let m: f64 =
                m.trim().parse().ok().filter(|m: &f64| *m > 0.0 && m.is_finite()).ok_or_else(
                    || format!("object_sizes entry {e:?}: {m:?} is not a size in metres > 0"),
                )?;
            out.insert(c.trim().to_owned(), m);
        }
        Ok(out)
    }
}

/// A depth image in metres, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Depth {
    pub stamp_ns: i64,
    pub width: u32,
    pub height: u32,
    pub metres: Vec<f32>,
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DepthError {
    #[error("depth encoding {0:?} is not 16UC1 (mm) or 32FC1 (m)")]
    Encoding(String),
    #[error("depth image {width}×{height} with step {step} needs {need} bytes, has {have}")]
    Short { width: u32, height: u32, step: u32, need: usize, have: usize },
}

impl Depth {
    /// Decodes a ROS depth image: `16UC1` in millimetres (0 invalid) or `32FC1` in metres (NaN
    /// or 0 invalid), either byte order.
    pub fn from_image(img: &Image) -> Result<Self, DepthError> {
        let bytes = match img.encoding.as_str() {
            "16UC1" | "mono16" => 2,
            "32FC1" => 4,
            e => return Err(DepthError::Encoding(e.to_owned())),
        };
        let (w, h) = (img.width as usize, img.height as usize);
        let step = img.step as usize;
        let need = if h == 0 { 0 } else { step * (h - 1) + w * bytes };
        if step < w * bytes || img.data.len() < need {
            return Err(DepthError::Short {
                width: img.width,
                height: img.height,
                step: img.step,
                need: need.max(w * bytes * h),
                have: img.data.len(),
            });
        }
        let big = img.is_bigendian != 0;
        let mut metres = Vec::with_capacity(w * h);
        for y in 0..h {
            let row = &img.data[y * step..y * step + w * bytes];
            for px in row.chunks_exact(bytes) {
                metres.push(if bytes == 2 {
                    let v = if big {
                        u16::from_be_bytes([px[0], px[1]])
                    } else {
                        u16::from_le_bytes([px[0], px[1]])
                    };
                    f32::from(v) / 1000.0
                } else {
                    let b = [px[0], px[1], px[2], px[3]];
                    if big { f32::from_be_bytes(b) } else { f32::from_le_bytes(b) }
                });
            }
        }
        Ok(Self {
            stamp_ns: img.header.stamp.as_nanos(),
            width: img.width,
            height: img.height,
            metres,
        })
    }
}

/// What a frame brings for placement: the camera, and per object its box and distance.
#[derive(Debug, Clone, PartialEq)]
pub struct FramePlacement {
    pub camera: Pinhole,
    /// The image's own `frame_id` (the optical frame the clouds go out in).
    pub frame_id: String,
    /// Per object, in the order of the frame's inputs.
    pub objects: Vec<(Box2, Distance)>,
}

/// `[u0, v0, u1, v1]` in image pixels.
pub type Box2 = [f64; 4];

/// Why a frame's clouds stay in the object frame in `cloud_frame:=camera`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NotPlaced {
    #[error("no CameraInfo received yet")]
    NoCameraInfo,
    #[error("CameraInfo unusable: {0}")]
    BadCameraInfo(#[from] CameraInfoError),
    #[error("no depth image of this stamp and object_size is 0: no distance")]
    NoDistance,
}

impl NotPlaced {
    pub fn reason(&self) -> &'static str {
        match self {
            Self::NoCameraInfo => "no_camera_info",
            Self::BadCameraInfo(CameraInfoError::SizeMismatch { .. }) => {
                "camera_info_size_mismatch"
            }
            Self::BadCameraInfo(_) => "camera_info_uncalibrated",
            Self::NoDistance => "no_distance",
        }
    }
}

/// The latest `CameraInfo` and the last few depth images.
#[derive(Debug, Default)]
pub struct CameraInputs {
    info: Option<CameraInfo>,
    depth: VecDeque<Depth>,
}

/// Depth images kept for pairing with images by stamp.
const DEPTH_QUEUE: usize = 8;

impl CameraInputs {
    pub fn set_info(&mut self, info: CameraInfo) {
        self.info = Some(info);
    }

    pub fn push_depth(&mut self, d: Depth) {
        if self.depth.len() == DEPTH_QUEUE {
            self.depth.pop_front();
        }
        self.depth.push_back(d);
    }

    /// The depth image nearest `stamp_ns`, within `slop_ns`.
    fn depth_for(&self, stamp_ns: i64, slop_ns: u64) -> Option<&Depth> {
        self.depth
            .iter()
            .filter(|d| d.stamp_ns.abs_diff(stamp_ns) <= slop_ns)
            .min_by_key(|d| d.stamp_ns.abs_diff(stamp_ns))
    }

    /// What placing a frame of `width × height` stamped `stamp_ns` needs, for objects with these
    /// boxes and classes. Each object's distance is its depth when a depth image of the stamp
    /// (within `slop_ns`) and of the image's size has valid pixels in its box, else the size
    /// prior of its class.
    pub fn plan(
        &self,
        (width, height): (u32, u32),
        stamp_ns: i64,
        slop_ns: u64,
        frame_id: &str,
        objects: &[(Box2, Option<String>)],
        sizes: &SizePrior,
    ) -> Result<FramePlacement, NotPlaced> {
        let info = self.info.as_ref().ok_or(NotPlaced::NoCameraInfo)?;
        let camera = Pinhole::from_camera_info(info)?;
        camera.check_image(width, height)?;
        let depth =
            self.depth_for(stamp_ns, slop_ns).filter(|d| (d.width, d.height) == (width, height));
        let mut out = Vec::with_capacity(objects.len());
        for (b, class) in objects {
            let measured = depth.and_then(|d| median_depth(&d.metres, d.width, d.height, *b));
            let distance = match (measured, sizes.for_class(class.as_deref())) {
                (Some(m), _) => Distance::Depth(m),
                (None, Some(s)) => Distance::Size(s),
                (None, None) => return Err(NotPlaced::NoDistance),
            };
            out.push((*b, distance));
        }
        Ok(FramePlacement { camera, frame_id: frame_id.to_owned(), objects: out })
    }
}

/// Sets `frame.placement` from the camera inputs as `cloud_frame:=camera` asks (each object's
/// box and class from `frame.regions`; depth within `slop_ns` of the frame's stamp), and counts
/// the outcome. A frame that cannot be placed keeps `placement: None`: its clouds stay in the
/// object frame.
pub fn place_frame(
    frame: &mut Frame,
    inputs: &CameraInputs,
    sizes: &SizePrior,
    slop_ns: u64,
    stats: &mut PlacementStats,
) -> Result<(), NotPlaced> {
    let planned = inputs.plan(
        frame.image_size,
        frame.header.stamp.as_nanos(),
        slop_ns,
        &frame.image_frame_id,
        &frame.regions,
        sizes,
    );
    match planned {
        Ok(p) => {
            for (_, d) in &p.objects {
                *stats.placed.entry(d.source()).or_default() += 1;
                stats.last_source = Some(d.source());
            }
            frame.placement = Some(p);
            Ok(())
        }
        Err(e) => {
            *stats.not_placed.entry(e.reason()).or_default() += 1;
            frame.placement = None;
            Err(e)
        }
    }
}

#[cfg(test)]
mod tests {
    use densepcr_msgs::builtin_interfaces::Time;
    use densepcr_msgs::std_msgs::Header;

    use super::*;

    fn info(w: u32, h: u32) -> CameraInfo {
        CameraInfo {
            width: w,
            height: h,
            k: [100.0, 0.0, f64::from(w) / 2.0, 0.0, 100.0, f64::from(h) / 2.0, 0.0, 0.0, 1.0],
            ..CameraInfo::default()
        }
    }

    fn depth_image(enc: &str, w: u32, h: u32, sec: i32, value: f32) -> Image {
        let data: Vec<u8> = (0..w * h)
            .flat_map(|_| match enc {
                "16UC1" => ((value * 1000.0) as u16).to_le_bytes().to_vec(),
                _ => value.to_le_bytes().to_vec(),
            })
            .collect();
        let bpp = if enc == "16UC1" { 2 } else { 4 };
        Image {
            header: Header { stamp: Time { sec, nanosec: 0 }, frame_id: "cam".into() },
            height: h,
            width: w,
            encoding: enc.into(),
            is_bigendian: 0,
            step: w * bpp,
            data,
        }
    }

    #[test]
    fn depth_images_decode_in_metres() {
        let d = Depth::from_image(&depth_image("16UC1", 4, 3, 1, 1.25)).expect("16UC1");
        assert_eq!((d.width, d.height, d.stamp_ns), (4, 3, 1_000_000_000));
        assert!(d.metres.iter().all(|m| (*m - 1.25).abs() < 1e-6));
        let d = Depth::from_image(&depth_image("32FC1", 2, 2, 0, 0.7)).expect("32FC1");
        assert_eq!(d.metres, vec![0.7; 4]);
        let mut bad = depth_image("32FC1", 2, 2, 0, 0.7);
        bad.data.truncate(10);
        assert!(matches!(Depth::from_image(&bad), Err(DepthError::Short { .. })));
        bad.encoding = "rgb8".into();
        assert!(matches!(Depth::from_image(&bad), Err(DepthError::Encoding(_))));
    }

    #[test]
    fn depth_when_it_is_there_else_the_class_prior_else_refused() {
        let mut c = CameraInputs::default();
        let objs = vec![
            ([10.0, 10.0, 30.0, 30.0], Some("cup".to_owned())),
            ([40.0, 5.0, 60.0, 25.0], None),
        ];
        let mut sizes = SizePrior { default: 0.5, by_class: BTreeMap::from([("cup".into(), 0.1)]) };
        assert_eq!(c.plan((64, 48), 0, 0, "cam", &objs, &sizes), Err(NotPlaced::NoCameraInfo));
        c.set_info(info(32, 24));
        assert_eq!(
            c.plan((64, 48), 0, 0, "cam", &objs, &sizes).map_err(|e| e.reason()),
            Err("camera_info_size_mismatch")
        );
        c.set_info(info(64, 48));
        let p = c.plan((64, 48), 0, 0, "cam", &objs, &sizes).expect("priors");
        assert_eq!(p.objects[0].1, Distance::Size(0.1));
        assert_eq!(p.objects[1].1, Distance::Size(0.5));
        c.push_depth(Depth::from_image(&depth_image("32FC1", 64, 48, 3, 2.0)).expect("depth"));
        let p = c.plan((64, 48), 3_000_000_000, 0, "cam", &objs, &sizes).expect("depth");
        assert_eq!(p.objects[0].1, Distance::Depth(2.0));
        // Another stamp, beyond the slop: the priors again; within it, the depth.
        let p = c.plan((64, 48), 4_000_000_000, 0, "cam", &objs, &sizes).expect("priors");
        assert_eq!(p.objects[0].1, Distance::Size(0.1));
        let p = c.plan((64, 48), 4_000_000_000, 1_000_000_000, "cam", &objs, &sizes).expect("slop");
        assert_eq!(p.objects[1].1, Distance::Depth(2.0));
        sizes.default = 0.0;
        assert_eq!(c.plan((64, 48), 9, 0, "cam", &objs, &sizes), Err(NotPlaced::NoDistance));
        assert_eq!(
            SizePrior::parse_classes(&["chair=0.9".into(), " cup = 0.1".into()]).expect("ok").len(),
            2
        );
        assert!(SizePrior::parse_classes(&["chair".into()]).is_err());
        assert!(SizePrior::parse_classes(&["chair=-1".into()]).is_err());
    }
}
