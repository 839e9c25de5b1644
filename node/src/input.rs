//! The one door from an input message or image file to a pipeline [`Frame`]: size check,
//! decode, validate, crop, resize, with the node's input parameters ([`InputSettings`]). The
//! live node, `replay`, `demo` and `infer` all come through here, so a parameter means the
//! same everywhere. Every way an image can be wrong maps to a short reason label that
//! `/diagnostics` counts.

use std::path::Path;

use densepcr_msgs::pixels::{compressed_to_rgb, image_to_rgb};
use densepcr_msgs::preprocess::{Crop, PreprocessError, crop_and_resize};
use densepcr_msgs::sensor_msgs::{CompressedImage, Image};
use densepcr_msgs::std_msgs::Header;
use image::RgbImage;

use densepcr_msgs::vision_msgs::Detection2DArray;

use crate::camera::Box2;
use crate::detections::{DetectionSettings, Skip, plan};
use crate::params::NodeParams;
use crate::pipeline::{Frame, Objects};

/// The node's parameters that decide how an input becomes a frame.
#[derive(Debug, Clone, PartialEq)]
pub struct InputSettings {
    /// `roi`: the centre square or a region of interest.
    pub crop: Crop,
    /// `frame_id`: replaces the image's when not empty.
    pub frame_id: String,
    /// `max_pixels`: largest width × height decoded.
    pub max_pixels: u64,
    /// `max_message_bytes`: largest payload read at all.
    pub max_message_bytes: u64,
    /// Side of the network's input: the loaded model's (`Config::image_side`).
    pub side: u32,
}

impl InputSettings {
    pub fn from_params(p: &NodeParams) -> Self {
        Self {
            crop: p.crop(),
            frame_id: p.frame_id.clone(),
            max_pixels: p.max_pixels,
            max_message_bytes: p.max_message_bytes,
            side: densepcr_model::net::INPUT_SIDE as u32,
        }
    }

    /// For the model that will run on the frames.
    pub fn for_model(mut self, cfg: &densepcr_model::net::Config) -> Self {
        self.side = u32::try_from(cfg.image_side).unwrap_or(u32::MAX);
        self
    }

    /// Rejects a payload over `max_message_bytes`, before anything records or decodes it.
    pub fn check_size(&self, msg: &impl ImagePayload) -> Result<(), Reject> {
        let (bytes, limit) = (msg.payload_len(), self.max_message_bytes);
        if bytes > limit { Err(Reject::TooLarge { bytes, limit }) } else { Ok(()) }
    }
}

impl Default for InputSettings {
    /// The node's defaults: centre square, the image's frame id, the default limits.
    fn default() -> Self {
        Self::from_params(&NodeParams::default())
    }
}

/// An image as it arrived, raw or compressed.
#[derive(Debug, Clone)]
pub enum InputImage {
    Raw(Image),
    Compressed(CompressedImage),
}

/// The input message types, by the size of their pixel data.
pub trait ImagePayload {
    /// Bytes of pixel data the message carries.
    fn payload_len(&self) -> u64;
}

impl ImagePayload for Image {
    fn payload_len(&self) -> u64 {
        self.data.len() as u64
    }
}

impl ImagePayload for CompressedImage {
    fn payload_len(&self) -> u64 {
        self.data.len() as u64
    }
}

/// Why an input was not used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Reject {
    #[error(transparent)]
    Pixels(#[from] densepcr_msgs::pixels::PixelError),
    #[error(transparent)]
    Crop(#[from] PreprocessError),
    #[error("message does not deserialize as {type_name}: {reason}")]
    Malformed { type_name: &'static str, reason: String },
    #[error("image payload of {bytes} bytes exceeds max_message_bytes ({limit})")]
    TooLarge { bytes: u64, limit: u64 },
}

impl Reject {
    /// A stable label per kind of problem.
    pub fn reason(&self) -> &'static str {
        match self {
            Self::Pixels(e) => e.reason(),
            Self::Crop(PreprocessError::ZeroSize(..)) => "zero_size",
            Self::Crop(PreprocessError::RoiOutside { .. }) => "roi_outside_image",
            Self::Crop(PreprocessError::SquareOutside { .. }) => "box_outside_image",
            Self::Malformed { .. } => "malformed_message",
            Self::TooLarge { .. } => "message_too_large",
        }
    }
}

impl ImagePayload for InputImage {
    fn payload_len(&self) -> u64 {
        match self {
            Self::Raw(m) => m.payload_len(),
            Self::Compressed(m) => m.payload_len(),
        }
    }
}

impl InputImage {
    /// An image file (PNG or JPEG) as the `CompressedImage` a camera would send, so it meets the
    /// node's decoder, limits and crop; `header` is its header (e.g. the file stem as frame id).
    pub fn from_file(path: &Path, header: Header) -> std::io::Result<Self> {
        let data = std::fs::read(path)?;
        let ext =
            path.extension().map(|e| e.to_string_lossy().to_ascii_lowercase()).unwrap_or_default();
        // The bytes decide the codec (`compressed_to_rgb`); the name is image_transport's label.
        let format = if matches!(ext.as_str(), "jpg" | "jpeg") { "jpeg" } else { "png" }.to_owned();
        Ok(Self::Compressed(CompressedImage { header, format, data }))
    }

    pub fn header(&self) -> &Header {
        match self {
            Self::Raw(m) => &m.header,
            Self::Compressed(m) => &m.header,
        }
    }

    /// The decoded RGB image.
    pub fn decode(&self, max_pixels: u64) -> Result<RgbImage, Reject> {
        Ok(match self {
            Self::Raw(m) => image_to_rgb(m, max_pixels)?,
            Self::Compressed(m) => compressed_to_rgb(m, max_pixels)?,
        })
    }
}

/// A decoded, preprocessed frame, with the 128×128 crop kept for viewers.
#[derive(Debug, Clone)]
pub struct Prepared {
    pub frame: Frame,
    /// The crop the network sees, 128×128 RGB; in the detections mode, the whole image.
    pub crop: RgbImage,
    /// The whole decoded image where `crop` is not it (the centre and roi modes), for viewers
    /// that show placed clouds on the image.
    pub image: Option<RgbImage>,
    /// Detections mode: the detections that were not reconstructed, and why.
    pub skipped: Vec<(u32, Skip)>,
}

/// The single-object modes' object box: the ROI itself (the whole image for an all-zero one),
/// or the centre square.
fn object_region(rgb: &RgbImage, crop: Crop) -> Box2 {
    let (w, h) = (f64::from(rgb.width()), f64::from(rgb.height()));
    match crop {
        Crop::Roi(r) if r.width > 0 && r.height > 0 => {
            let (x, y) = (f64::from(r.x_offset), f64::from(r.y_offset));
            [x, y, x + f64::from(r.width), y + f64::from(r.height)]
        }
        Crop::Roi(_) => [0.0, 0.0, w, h],
        _ => {
            let side = w.min(h);
            let (x0, y0) = (((w - side) / 2.0).floor(), ((h - side) / 2.0).floor());
            [x0, y0, x0 + side, y0 + side]
        }
    }
}

/// Checks, decodes and preprocesses one image as `settings` say.
pub fn prepare(
    msg: &InputImage,
    sequence: u64,
    settings: &InputSettings,
) -> Result<Prepared, Reject> {
    settings.check_size(msg)?;
    let rgb = msg.decode(settings.max_pixels)?;
    let small = crop_and_resize(&rgb, settings.crop, settings.side)?;
    let input = small.pixels().flat_map(|p| p.0).map(f32::from).collect();
    let mut header = msg.header().clone();
    let image_frame_id = header.frame_id.clone();
    if !settings.frame_id.is_empty() {
        settings.frame_id.clone_into(&mut header.frame_id);
    }
    Ok(Prepared {
        frame: Frame {
            header,
            sequence,
            input,
            objects: None,
            regions: vec![(object_region(&rgb, settings.crop), None)],
            image_size: rgb.dimensions(),
            image_frame_id,
            placement: None,
        },
        crop: small,
        image: Some(rgb),
        skipped: Vec::new(),
    })
}

/// Checks and decodes one image and crops each chosen detection of the array paired with it
/// (`input:=detections`): one network input per object, in array order. The frame has the
/// image's header; an array without usable detections gives a frame without objects.
pub fn prepare_detections(
    msg: &InputImage,
    detections: &Detection2DArray,
    sequence: u64,
    settings: &InputSettings,
    choose: &DetectionSettings,
) -> Result<Prepared, Reject> {
    settings.check_size(msg)?;
    let rgb = msg.decode(settings.max_pixels)?;
    let p = plan(&detections.detections, rgb.width(), rgb.height(), choose);
    let mut input = Vec::with_capacity(p.selected.len() * (settings.side as usize).pow(2) * 3);
    let mut objects = Objects::default();
    let mut regions = Vec::with_capacity(p.selected.len());
    for sel in &p.selected {
        let Some(d) = detections.detections.get(sel.index as usize) else { continue };
        let small = crop_and_resize(&rgb, sel.crop, settings.side)?;
        input.extend(small.pixels().flat_map(|px| px.0).map(f32::from));
        objects.ids.push(sel.index);
        objects.detections.push(d.clone());
        let (c, (w, h)) = (&d.bbox.center.position, (d.bbox.size_x, d.bbox.size_y));
        let class = d
            .results
            .iter()
            .max_by(|a, b| a.hypothesis.score.total_cmp(&b.hypothesis.score))
            .map(|r| r.hypothesis.class_id.clone());
        regions.push(([c.x - w / 2.0, c.y - h / 2.0, c.x + w / 2.0, c.y + h / 2.0], class));
    }
    let mut header = msg.header().clone();
    let image_frame_id = header.frame_id.clone();
    if !settings.frame_id.is_empty() {
        settings.frame_id.clone_into(&mut header.frame_id);
    }
    Ok(Prepared {
        frame: Frame {
            header,
            sequence,
            input,
            objects: Some(objects),
            regions,
            image_size: rgb.dimensions(),
            image_frame_id,
            placement: None,
        },
        crop: rgb,
        image: None,
        skipped: p.skipped,
    })
}

#[cfg(test)]
mod tests {
    use densepcr_model::net::INPUT_SIDE;
    use densepcr_msgs::preprocess::to_network_input;

    const INPUT_LEN: usize = INPUT_SIDE * INPUT_SIDE * 3;
    const SIDE: u32 = INPUT_SIDE as u32;

    use super::*;

    fn image(w: u32, h: u32) -> Image {
        Image {
            header: Header { frame_id: "camera".into(), ..Header::default() },
            height: h,
            width: w,
            encoding: "rgb8".into(),
            is_bigendian: 0,
            step: w * 3,
            data: (0..w * h * 3).map(|i| (i % 256) as u8).collect(),
        }
    }

    #[test]
    fn prepare_matches_the_library_preprocessing() {
        let msg = image(64, 48);
        let s = |frame_id: &str| InputSettings {
            frame_id: frame_id.into(),
            max_pixels: 1 << 20,
            ..InputSettings::default()
        };
        let p = prepare(&InputImage::Raw(msg.clone()), 7, &s("")).expect("valid");
        assert_eq!(p.frame.input.len(), INPUT_LEN);
        assert_eq!(p.frame.sequence, 7);
        assert_eq!(p.frame.header.frame_id, "camera");
        let rgb = image_to_rgb(&msg, 1 << 20).expect("decodes");
        assert_eq!(
            p.frame.input,
            to_network_input(&rgb, Crop::CentreSquare, SIDE).expect("preprocesses")
        );
        let q = prepare(&InputImage::Raw(msg), 8, &s("object")).expect("valid");
        assert_eq!(q.frame.header.frame_id, "object");
    }

    #[test]
    fn each_problem_has_its_reason() {
        let mut short = image(8, 8);
        short.data.truncate(10);
        let mut enc = image(8, 8);
        enc.encoding = "yuv422".into();
        let big = image(8, 8);
        let jpeg = CompressedImage {
            header: Header::default(),
            format: "jpeg".into(),
            data: vec![0xff, 0xd8, 1, 2, 3],
        };
        let roi = densepcr_msgs::sensor_msgs::RegionOfInterest {
            x_offset: 100,
            y_offset: 0,
            width: 4,
            height: 4,
            do_rectify: false,
        };
        let cases = [
            (InputImage::Raw(short), Crop::CentreSquare, 1 << 20, "data_too_short"),
            (InputImage::Raw(enc), Crop::CentreSquare, 1 << 20, "unknown_encoding"),
            (InputImage::Raw(big.clone()), Crop::CentreSquare, 10, "too_many_pixels"),
            (InputImage::Compressed(jpeg), Crop::CentreSquare, 1 << 20, "corrupt_codec_data"),
            (InputImage::Raw(big), Crop::Roi(roi), 1 << 20, "roi_outside_image"),
        ];
        for (msg, crop, max_pixels, want) in cases {
            let e =
                prepare(&msg, 0, &InputSettings { crop, max_pixels, ..InputSettings::default() })
                    .expect_err(want);
            assert_eq!(e.reason(), want, "{e}");
        }
        let big = InputImage::Raw(image(64, 64));
        let e = prepare(
            &big,
            0,
            &InputSettings { max_message_bytes: 4096, ..InputSettings::default() },
        )
        .expect_err("too large");
        assert_eq!(e.reason(), "message_too_large", "{e}");
    }

    #[test]
    fn each_chosen_detection_becomes_one_input_in_array_order() {
        use densepcr_msgs::vision_msgs::{BoundingBox2D, Detection2D, Point2D, Pose2D};
        let msg = image(120, 80);
        let rgb = image_to_rgb(&msg, 1 << 20).expect("decodes");
        let det = |cx: f64, cy: f64, w: f64| Detection2D {
            bbox: BoundingBox2D {
                center: Pose2D { position: Point2D { x: cx, y: cy }, theta: 0.0 },
                size_x: w,
                size_y: w / 2.0,
            },
            ..Detection2D::default()
        };
        let dets = Detection2DArray {
            header: Header::default(),
            detections: vec![det(30.0, 40.0, 40.0), det(10.0, 10.0, 2.0), det(100.0, 60.0, 50.0)],
        };
        let choose = DetectionSettings { margin: 0.0, ..DetectionSettings::default() };
        let settings = InputSettings { frame_id: "cam".into(), ..InputSettings::default() };
        let p =
            prepare_detections(&InputImage::Raw(msg), &dets, 3, &settings, &choose).expect("valid");
        let objects = p.frame.objects.clone().expect("objects");
        assert_eq!(objects.ids, [0, 2]);
        assert_eq!(objects.detections, [dets.detections[0].clone(), dets.detections[2].clone()]);
        assert_eq!(p.skipped, [(1, Skip::Small)]);
        assert_eq!((p.frame.sequence, p.frame.header.frame_id.as_str()), (3, "cam"));
        let want = [
            to_network_input(&rgb, Crop::Square { x0: 10, y0: 20, side: 40 }, SIDE).expect("a"),
            to_network_input(&rgb, Crop::Square { x0: 75, y0: 35, side: 50 }, SIDE).expect("c"),
        ]
        .concat();
        assert_eq!(p.frame.input, want);
        assert_eq!(p.crop.dimensions(), (120, 80));
        // Nothing usable: a frame without objects, still with the image's header.
        let none = Detection2DArray { header: Header::default(), detections: vec![] };
        let msg = InputImage::Raw(image(120, 80));
        let p = prepare_detections(&msg, &none, 4, &settings, &choose).expect("valid");
        assert_eq!(p.frame.objects, Some(Objects::default()));
        assert!(p.frame.input.is_empty());
    }

    #[test]
    fn an_image_file_comes_through_the_same_door() {
        let msg = image(90, 60);
        let rgb = image_to_rgb(&msg, 1 << 20).expect("decodes");
        let path = std::env::temp_dir().join(format!("densepcr-input-{}.png", std::process::id()));
        rgb.save(&path).expect("png");
        let roi = densepcr_msgs::sensor_msgs::RegionOfInterest {
            x_offset: 10,
            y_offset: 5,
            width: 30,
            height: 40,
            do_rectify: false,
        };
        let settings = InputSettings {
            crop: Crop::Roi(roi),
            frame_id: "object".into(),
            ..InputSettings::default()
        };
        let file =
            InputImage::from_file(&path, Header { frame_id: "stem".into(), ..Header::default() })
                .expect("reads");
        let p = prepare(&file, 0, &settings).expect("valid");
        assert_eq!(
            p.frame.input,
            to_network_input(&rgb, Crop::Roi(roi), SIDE).expect("preprocesses")
        );
        assert_eq!(p.frame.header.frame_id, "object");
        std::fs::remove_file(&path).ok();
    }
}
