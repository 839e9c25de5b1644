//! `sensor_msgs/Image` and `sensor_msgs/CompressedImage` → RGB8.
//!
//! Every way an input can be wrong has its own error, and sizes are checked against a pixel
//! limit before anything is allocated, so a camera sending garbage costs a warning, not memory.

use image::{ImageFormat, ImageReader, Limits, RgbImage};

use crate::sensor_msgs::{CompressedImage, Image};

/// Default bound on width × height of one input image (50 Mpx).
pub const DEFAULT_MAX_PIXELS: u64 = 50_000_000;

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PixelError {
    #[error(
        "unsupported image encoding {0:?} (supported: rgb8, bgr8, rgba8, bgra8, mono8, mono16)"
    )]
    UnknownEncoding(String),
    #[error("image has zero size ({width}×{height})")]
    ZeroSize { width: u32, height: u32 },
    #[error("image of {width}×{height} exceeds the limit of {limit} pixels")]
    TooManyPixels { width: u32, height: u32, limit: u64 },
    #[error("image step {step} is less than width × bytes per pixel = {min}")]
    StepTooSmall { step: u32, min: u64 },
    #[error("image data has {actual} bytes, height × step needs {expected}")]
    DataTooShort { expected: u64, actual: usize },
    #[error("image data has {actual} bytes, height × step is only {expected}")]
    DataTooLong { expected: u64, actual: usize },
    #[error("unsupported compressed image format {0:?} (supported: jpeg, png)")]
    UnknownFormat(String),
    #[error("corrupt {format} data: {reason}")]
    Codec { format: &'static str, reason: String },
}

impl PixelError {
    /// A short stable label for counting rejects by reason (in `/diagnostics`).
    pub fn reason(&self) -> &'static str {
        match self {
            Self::UnknownEncoding(_) => "unknown_encoding",
            Self::ZeroSize { .. } => "zero_size",
            Self::TooManyPixels { .. } => "too_many_pixels",
            Self::StepTooSmall { .. } => "step_too_small",
            Self::DataTooShort { .. } => "data_too_short",
            Self::DataTooLong { .. } => "data_too_long",
            Self::UnknownFormat(_) => "unknown_format",
            Self::Codec { .. } => "corrupt_codec_data",
        }
    }
}

/// Raw encodings we read, with their bytes per pixel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Encoding {
    Rgb8,
    Bgr8,
    Rgba8,
    Bgra8,
    Mono8,
    Mono16,
}

impl Encoding {
    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "rgb8" => Self::Rgb8,
            "bgr8" => Self::Bgr8,
            "rgba8" => Self::Rgba8,
            "bgra8" => Self::Bgra8,
            "mono8" => Self::Mono8,
            "mono16" => Self::Mono16,
            _ => return None,
        })
    }

    fn bytes_per_pixel(self) -> u64 {
        match self {
            Self::Rgb8 | Self::Bgr8 => 3,
            Self::Rgba8 | Self::Bgra8 => 4,
            Self::Mono8 => 1,
            Self::Mono16 => 2,
        }
    }
}

fn check_size(width: u32, height: u32, max_pixels: u64) -> Result<(), PixelError> {
    if width == 0 || height == 0 {
        return Err(PixelError::ZeroSize { width, height });
    }
    if u64::from(width) * u64::from(height) > max_pixels {
        return Err(PixelError::TooManyPixels { width, height, limit: max_pixels });
    }
    Ok(())
}

/// Decodes a raw `sensor_msgs/Image` to RGB8, honouring `step` padding and `is_bigendian`.
pub fn image_to_rgb(msg: &Image, max_pixels: u64) -> Result<RgbImage, PixelError> {
    let encoding = Encoding::parse(&msg.encoding)
        .ok_or_else(|| PixelError::UnknownEncoding(msg.encoding.clone()))?;
    let (width, height) = (msg.width, msg.height);
    check_size(width, height, max_pixels)?;
    let bpp = encoding.bytes_per_pixel();
    let row = u64::from(width) * bpp;
    if u64::from(msg.step) < row {
        return Err(PixelError::StepTooSmall { step: msg.step, min: row });
    }
    let expected = u64::from(msg.step) * u64::from(height);
    let actual = msg.data.len();
    if (actual as u64) < expected {
        return Err(PixelError::DataTooShort { expected, actual });
    }
    if actual as u64 > expected {
        return Err(PixelError::DataTooLong { expected, actual });
    }
    let (w, row, step) = (width as usize, row as usize, msg.step as usize);
    let mut out = Vec::with_capacity(w * height as usize * 3);
    for line in msg.data.chunks_exact(step) {
        let line = &line[..row];
        match encoding {
            Encoding::Rgb8 => out.extend_from_slice(line),
            Encoding::Bgr8 => {
                line.chunks_exact(3).for_each(|p| out.extend_from_slice(&[p[2], p[1], p[0]]))
            }
            Encoding::Rgba8 => line.chunks_exact(4).for_each(|p| out.extend_from_slice(&p[..3])),
            Encoding::Bgra8 => {
                line.chunks_exact(4).for_each(|p| out.extend_from_slice(&[p[2], p[1], p[0]]))
            }
            Encoding::Mono8 => line.iter().for_each(|&v| out.extend_from_slice(&[v, v, v])),
            Encoding::Mono16 => line.chunks_exact(2).for_each(|p| {
                // The high byte: the 16-bit range mapped onto 8 bits.
                let v = if msg.is_bigendian != 0 { p[0] } else { p[1] };
                out.extend_from_slice(&[v, v, v]);
            }),
        }
    }
    // Sizes were checked above, so the buffer always has width × height × 3 bytes.
    RgbImage::from_raw(width, height, out).ok_or(PixelError::ZeroSize { width, height })
}

/// The codec named by an `image_transport` format string (`jpeg`, `png`,
/// `rgb8; jpeg compressed bgr8`, …); `None` for an empty string (sniff the data).
fn codec_of_format(format: &str) -> Result<Option<ImageFormat>, PixelError> {
    let lower = format.to_ascii_lowercase();
    if lower.trim().is_empty() {
        return Ok(None);
    }
    if lower.contains("compresseddepth") {
        return Err(PixelError::UnknownFormat(format.to_owned()));
    }
    let codec = lower.split(|c: char| !c.is_ascii_alphanumeric()).find_map(|t| match t {
        "jpeg" | "jpg" => Some(ImageFormat::Jpeg),
        "png" => Some(ImageFormat::Png),
        _ => None,
    });
    codec.map(Some).ok_or_else(|| PixelError::UnknownFormat(format.to_owned()))
}

fn format_name(f: ImageFormat) -> &'static str {
    match f {
        ImageFormat::Png => "png",
        _ => "jpeg",
    }
}

/// Decodes a `sensor_msgs/CompressedImage` (JPEG or PNG) to RGB8. The header's size is read
/// and checked against `max_pixels` before the pixels are decoded.
pub fn compressed_to_rgb(msg: &CompressedImage, max_pixels: u64) -> Result<RgbImage, PixelError> {
    let named = codec_of_format(&msg.format)?;
    // The bytes decide the codec (image_transport's format string names the codec, but a
    // mislabelled stream is common); the name is the fallback when the bytes say nothing.
    let format = image::guess_format(&msg.data)
        .ok()
        .filter(|f| matches!(f, ImageFormat::Jpeg | ImageFormat::Png))
        .or(named)
        .ok_or_else(|| PixelError::Codec {
            format: "jpeg/png",
            reason: "not a JPEG or PNG stream".into(),
        })?;
    let codec_err = |e: image::ImageError| PixelError::Codec {
        format: format_name(format),
        reason: e.to_string(),
    };
    let reader = || ImageReader::with_format(std::io::Cursor::new(&msg.data[..]), format);
    let (width, height) = reader().into_dimensions().map_err(codec_err)?;
    check_size(width, height, max_pixels)?;
    let mut limits = Limits::default();
    limits.max_image_width = Some(width);
    limits.max_image_height = Some(height);
    // Room for the decoded image in its widest pixel type (RGBA16) plus the codec's own buffers.
    limits.max_alloc = Some(u64::from(width) * u64::from(height) * 8 + (64 << 20));
    let mut decoder = reader();
    decoder.limits(limits);
    let decoded = decoder.decode().map_err(codec_err)?;
    Ok(decoded.into_rgb8())
}
