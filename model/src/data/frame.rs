//! Which way a source's meshes face, and the rotation about +y that turns them to the canonical
//! frame (y up, front towards +z). Sources whose up axis is not +y (Sweet Home 3D) have their
//! own `modelRotation`; the mesh layouts read here are all y up.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use super::mesh::TriMesh;

/// The axis a model's front faces in its file (up being +y).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Front {
    /// `+x` (ShapeNetCore v1, as its README states).
    PosX,
    /// `-x`.
    NegX,
    /// `+z`: already canonical.
    PosZ,
    /// `-z` (ShapeNetCore v2, as its README states).
    NegZ,
}

impl Front {
    /// The rotation about +y (row-major, `p ← R p`) that turns this front to +z.
    pub fn to_canonical(self) -> [[f32; 3]; 3] {
        match self {
            // (x, y, z) → (-z, y, x): +x goes to +z.
            Front::PosX => [[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]],
            // (x, y, z) → (z, y, -x): -x goes to +z.
            Front::NegX => [[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]],
            Front::PosZ => [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            // Half a turn: (x, y, z) → (-x, y, -z).
            Front::NegZ => [[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]],
        }
    }

    /// Whether the rotation is the identity.
    pub fn is_canonical(self) -> bool {
        self == Front::PosZ
    }

    /// Turns `mesh` so this front faces +z (nothing to do for +z).
    pub fn apply(self, mesh: &mut TriMesh) {
        if !self.is_canonical() {
            mesh.transform_linear(&self.to_canonical());
        }
    }
}

impl fmt::Display for Front {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Front::PosX => "+x",
            Front::NegX => "-x",
            Front::PosZ => "+z",
            Front::NegZ => "-z",
        })
    }
}

impl FromStr for Front {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "+x" | "x" => Ok(Front::PosX),
            "-x" => Ok(Front::NegX),
            "+z" | "z" => Ok(Front::PosZ),
            "-z" => Ok(Front::NegZ),
            other => Err(format!("`{other}` is not a front axis: use +x, -x, +z or -z (up is always +y)")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn apply(m: [[f32; 3]; 3], p: [f32; 3]) -> [f32; 3] {
        [0, 1, 2].map(|r| m[r][0] * p[0] + m[r][1] * p[1] + m[r][2] * p[2])
    }

    #[test]
    fn every_front_turns_to_plus_z_keeping_up_and_handedness() {
        for (front, axis) in [
            (Front::PosX, [1.0, 0.0, 0.0]),
            (Front::NegX, [-1.0, 0.0, 0.0]),
            (Front::PosZ, [0.0, 0.0, 1.0]),
            (Front::NegZ, [0.0, 0.0, -1.0]),
        ] {
            let m = front.to_canonical();
            assert_eq!(apply(m, axis), [0.0, 0.0, 1.0], "{front}");
            assert_eq!(apply(m, [0.0, 1.0, 0.0]), [0.0, 1.0, 0.0], "{front}");
            // A rotation, not a mirror: det = +1.
            let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
                + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
            assert_eq!(det, 1.0, "{front}");
            assert_eq!(front.to_string().parse::<Front>().unwrap(), front);
        }
        assert!("+y".parse::<Front>().is_err());
    }
}
