//! From an input message to a pipeline [`Frame`]: decode, validate, crop, resize. Every way an
//! image can be wrong maps to a short reason label that `/diagnostics` counts.

use densepcr_msgs::pixels::{compressed_to_rgb, image_to_rgb};
use densepcr_msgs::preprocess::{Crop, PreprocessError, crop_and_resize};
use densepcr_msgs::sensor_msgs::{CompressedImage, Image};
use densepcr_msgs::std_msgs::Header;
use image::RgbImage;

use crate::pipeline::Frame;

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
            Self::Malformed { .. } => "malformed_message",
            Self::TooLarge { .. } => "message_too_large",
        }
    }
}

impl InputImage {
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
    /// The crop the network sees, 128×128 RGB.
    pub crop: RgbImage,
}

/// Decodes and preprocesses one image; `frame_id` (if not empty) replaces the image's.
pub fn prepare(msg: &InputImage, sequence: u64, crop: Crop, frame_id: &str, max_pixels: u64) -> Result<Prepared, Reject> {
    let rgb = msg.decode(max_pixels)?;
    let small = crop_and_resize(&rgb, crop)?;
    let input = small.pixels().flat_map(|p| p.0).map(f32::from).collect();
    let mut header = msg.header().clone();
    if !frame_id.is_empty() {
        frame_id.clone_into(&mut header.frame_id);
    }
    Ok(Prepared { frame: Frame { header, sequence, input }, crop: small })
}

#[cfg(test)]
mod tests {
    use densepcr_msgs::preprocess::{INPUT_LEN, to_network_input};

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
        let p = prepare(&InputImage::Raw(msg.clone()), 7, Crop::CentreSquare, "", 1 << 20).expect("valid");
        assert_eq!(p.frame.input.len(), INPUT_LEN);
        assert_eq!(p.frame.sequence, 7);
        assert_eq!(p.frame.header.frame_id, "camera");
        let rgb = image_to_rgb(&msg, 1 << 20).expect("decodes");
        assert_eq!(p.frame.input, to_network_input(&rgb, Crop::CentreSquare).expect("preprocesses"));
        let q = prepare(&InputImage::Raw(msg), 8, Crop::CentreSquare, "object", 1 << 20).expect("valid");
        assert_eq!(q.frame.header.frame_id, "object");
    }

    #[test]
    fn each_problem_has_its_reason() {
        let mut short = image(8, 8);
        short.data.truncate(10);
        let mut enc = image(8, 8);
        enc.encoding = "yuv422".into();
        let big = image(8, 8);
        let jpeg = CompressedImage { header: Header::default(), format: "jpeg".into(), data: vec![0xff, 0xd8, 1, 2, 3] };
        let roi = densepcr_msgs::sensor_msgs::RegionOfInterest { x_offset: 100, y_offset: 0, width: 4, height: 4, do_rectify: false };
        let cases = [
            (InputImage::Raw(short), Crop::CentreSquare, 1 << 20, "data_too_short"),
            (InputImage::Raw(enc), Crop::CentreSquare, 1 << 20, "unknown_encoding"),
            (InputImage::Raw(big.clone()), Crop::CentreSquare, 10, "too_many_pixels"),
            (InputImage::Compressed(jpeg), Crop::CentreSquare, 1 << 20, "corrupt_codec_data"),
            (InputImage::Raw(big), Crop::Roi(roi), 1 << 20, "roi_outside_image"),
        ];
        for (msg, crop, max, want) in cases {
            let e = prepare(&msg, 0, crop, "", max).expect_err(want);
            assert_eq!(e.reason(), want, "{e}");
        }
    }
}
