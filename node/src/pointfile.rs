//! Point clouds as files other tools open: PLY (binary little-endian or ASCII), PCD (binary or
//! ASCII, PCL's v0.7 header) and NumPy `.npy` (float32, shape (N, 3)).

use std::io::Write;
use std::path::Path;

/// A point file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// PLY, binary little-endian (MeshLab, CloudCompare, Open3D).
    Ply,
    /// PLY, ASCII.
    PlyAscii,
    /// PCD v0.7, binary (PCL).
    Pcd,
    /// PCD v0.7, ASCII.
    PcdAscii,
    /// NumPy .npy, float32 (N, 3).
    Npy,
}

impl Format {
    pub fn extension(self) -> &'static str {
        match self {
            Self::Ply | Self::PlyAscii => "ply",
            Self::Pcd | Self::PcdAscii => "pcd",
            Self::Npy => "npy",
        }
    }
}

/// The bytes of `points` in `format`.
pub fn encode(points: &[[f32; 3]], format: Format) -> Vec<u8> {
    let n = points.len();
    let mut out = Vec::with_capacity(n * 12 + 256);
    match format {
        Format::Ply | Format::PlyAscii => {
            let kind = if format == Format::Ply { "binary_little_endian" } else { "ascii" };
            let header = format!(
                "ply\nformat {kind} 1.0\ncomment densepcr reconstruction\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
            );
            out.extend_from_slice(header.as_bytes());
        }
        Format::Pcd | Format::PcdAscii => {
            let kind = if format == Format::Pcd { "binary" } else { "ascii" };
            let header = format!(
                "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {kind}\n"
            );
            out.extend_from_slice(header.as_bytes());
        }
        Format::Npy => {
            // NPY v1.0: magic, version, header length, a dict padded so data starts at a
            // multiple of 64 bytes, ending in '\n'.
            let dict = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({n}, 3), }}");
            let unpadded = 10 + dict.len() + 1;
            let pad = (64 - unpadded % 64) % 64;
            let header = format!("{dict}{}\n", " ".repeat(pad));
            out.extend_from_slice(b"\x93NUMPY\x01\x00");
            out.extend_from_slice(&(header.len() as u16).to_le_bytes());
            out.extend_from_slice(header.as_bytes());
        }
    }
    match format {
        Format::PlyAscii | Format::PcdAscii => {
            for p in points {
                // `{}` prints the shortest decimal that reads back as the same f32.
                out.extend_from_slice(format!("{} {} {}\n", p[0], p[1], p[2]).as_bytes());
            }
        }
        _ => {
            for p in points {
                for v in p {
                    out.extend_from_slice(&v.to_le_bytes());
                }
            }
        }
    }
    out
}

/// Writes `points` to `path` in `format`.
pub fn write(path: &Path, points: &[[f32; 3]], format: Format) -> std::io::Result<()> {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    f.write_all(&encode(points, format))?;
    f.flush()
}

#[cfg(test)]
mod tests {
    use super::*;

    const PTS: [[f32; 3]; 2] = [[0.5, -1.25, 3.0], [1e-3, 2.5, -0.1]];

    #[test]
    fn ply_binary_layout() {
        let b = encode(&PTS, Format::Ply);
        let text = String::from_utf8_lossy(&b);
        let end = text.find("end_header\n").map(|i| i + "end_header\n".len()).unwrap_or(0);
        assert!(text.starts_with("ply\nformat binary_little_endian 1.0\n"));
        assert!(text.contains("element vertex 2\n"));
        assert_eq!(b.len() - end, 24);
        assert_eq!(&b[end..end + 4], &0.5f32.to_le_bytes());
    }

    #[test]
    fn ascii_formats_read_back_exactly() {
        for f in [Format::PlyAscii, Format::PcdAscii] {
            let text = String::from_utf8(encode(&PTS, f)).expect("utf8");
            let rows: Vec<[f32; 3]> = text
                .lines()
                .filter(|l| {
                    l.split(' ').count() == 3 && l.split(' ').all(|t| t.parse::<f32>().is_ok())
                })
                .map(|l| {
                    let v: Vec<f32> = l.split(' ').map(|t| t.parse().unwrap_or(f32::NAN)).collect();
                    [v[0], v[1], v[2]]
                })
                .collect();
            assert_eq!(rows, PTS.to_vec(), "{f:?}");
        }
    }

    #[test]
    fn pcd_header() {
        let b = encode(&PTS, Format::Pcd);
        let text = String::from_utf8_lossy(&b);
        for line in ["VERSION 0.7\n", "FIELDS x y z\n", "WIDTH 2\n", "POINTS 2\n", "DATA binary\n"]
        {
            assert!(text.contains(line), "{line}");
        }
        assert!(b.ends_with(&(-0.1f32).to_le_bytes()));
    }

    #[test]
    fn npy_header_is_aligned() {
        let b = encode(&PTS, Format::Npy);
        assert_eq!(&b[..8], b"\x93NUMPY\x01\x00");
        let hlen = u16::from_le_bytes([b[8], b[9]]) as usize;
        assert_eq!((10 + hlen) % 64, 0);
        assert_eq!(b.len(), 10 + hlen + 24);
        assert!(String::from_utf8_lossy(&b[10..10 + hlen]).contains("'shape': (2, 3)"));
    }
}
