//! Which way a source's meshes face, and the rotation about +y that turns them to the canonical
//! frame (y up, front towards +z). Sources whose up axis is not +y (Sweet Home 3D) have their
//! own `modelRotation`; the published layouts read here are all y up. A folder of meshes may
//! be z up (CAD, ROS, Blender, ModelNet): [`Orientation`] turns any file axis up first.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::Point;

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
        self.apply_points(&mut mesh.positions);
    }

    /// Turns `points` so this front faces +z (nothing to do for +z).
    pub fn apply_points(self, points: &mut [Point]) {
        if self.is_canonical() {
            return;
        }
        let m = self.to_canonical();
        for p in points {
            let q = *p;
            for (r, row) in m.iter().enumerate() {
                p[r] = row[0] * q[0] + row[1] * q[1] + row[2] * q[2];
            }
        }
    }
}

impl Front {
    /// The file axis this front is.
    pub fn axis(self) -> Axis {
        match self {
            Front::PosX => Axis::PosX,
            Front::NegX => Axis::NegX,
            Front::PosZ => Axis::PosZ,
            Front::NegZ => Axis::NegZ,
        }
    }
}

impl fmt::Display for Front {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.axis().fmt(f)
    }
}

impl FromStr for Front {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let not_front =
            || format!("`{}` is not a front axis: use +x, -x, +z or -z (up is +y)", s.trim());
        s.parse::<Axis>().ok().and_then(Axis::as_front).ok_or_else(not_front)
    }
}

/// A signed coordinate axis of a mesh file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Axis {
    /// `+x`.
    PosX,
    /// `-x`.
    NegX,
    /// `+y`.
    PosY,
    /// `-y`.
    NegY,
    /// `+z`.
    PosZ,
    /// `-z`.
    NegZ,
}

impl Axis {
    /// The unit vector.
    pub fn vector(self) -> [f32; 3] {
        match self {
            Axis::PosX => [1.0, 0.0, 0.0],
            Axis::NegX => [-1.0, 0.0, 0.0],
            Axis::PosY => [0.0, 1.0, 0.0],
            Axis::NegY => [0.0, -1.0, 0.0],
            Axis::PosZ => [0.0, 0.0, 1.0],
            Axis::NegZ => [0.0, 0.0, -1.0],
        }
    }

    /// The rotation (row-major, `p ← R p`) that turns this axis to +y: a quarter or half turn
    /// about x (for ±z, −y) or z (for ±x). For `+z` it is `(x, y, z) → (x, z, −y)`, which takes
    /// `−y` to `+z`: a z-up file whose models face −y (Blender's front) comes out canonical.
    pub fn up_to_canonical(self) -> [[f32; 3]; 3] {
        match self {
            Axis::PosY => [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            Axis::NegY => [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]],
            Axis::PosZ => [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]],
            Axis::NegZ => [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]],
            Axis::PosX => [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]],
            Axis::NegX => [[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]],
        }
    }

    /// This axis as a front of a y-up file, if it is horizontal.
    pub fn as_front(self) -> Option<Front> {
        match self {
            Axis::PosX => Some(Front::PosX),
            Axis::NegX => Some(Front::NegX),
            Axis::PosZ => Some(Front::PosZ),
            Axis::NegZ => Some(Front::NegZ),
            Axis::PosY | Axis::NegY => None,
        }
    }

    fn from_vector(v: [f32; 3]) -> Option<Axis> {
        [Axis::PosX, Axis::NegX, Axis::PosY, Axis::NegY, Axis::PosZ, Axis::NegZ]
            .into_iter()
            .find(|a| a.vector() == v)
    }
}

impl fmt::Display for Axis {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Axis::PosX => "+x",
            Axis::NegX => "-x",
            Axis::PosY => "+y",
            Axis::NegY => "-y",
            Axis::PosZ => "+z",
            Axis::NegZ => "-z",
        })
    }
}

impl FromStr for Axis {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "+x" | "x" => Ok(Axis::PosX),
            "-x" => Ok(Axis::NegX),
            "+y" | "y" => Ok(Axis::PosY),
            "-y" => Ok(Axis::NegY),
            "+z" | "z" => Ok(Axis::PosZ),
            "-z" => Ok(Axis::NegZ),
            other => Err(format!("`{other}` is not an axis: use +x, -x, +y, -y, +z or -z")),
        }
    }
}

fn mul(m: &[[f32; 3]; 3], v: [f32; 3]) -> [f32; 3] {
    [0, 1, 2].map(|r| m[r][0] * v[0] + m[r][1] * v[1] + m[r][2] * v[2])
}

/// How a folder's mesh files lie: which file axis is up and which the models face. Turned to
/// the canonical frame by the up turn ([`Axis::up_to_canonical`]) and then the turn about +y
/// that takes the front to +z.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Orientation {
    up: Axis,
    /// The front after the up turn.
    front: Front,
}

impl Default for Orientation {
    /// y up, front +z: already canonical.
    fn default() -> Self {
        Orientation { up: Axis::PosY, front: Front::PosZ }
    }
}

impl Orientation {
    /// Files with `up` up and models facing `front` (both file axes). Without a front, the axis
    /// the up turn takes to +z: `+z` for y up, `−y` for z up (Blender's front). Fails when
    /// `front` is `up` or its opposite.
    pub fn new(up: Axis, front: Option<Axis>) -> Result<Self, String> {
        let turn = up.up_to_canonical();
        let Some(front_axis) = front else { return Ok(Orientation { up, front: Front::PosZ }) };
        let turned = Axis::from_vector(mul(&turn, front_axis.vector()));
        match turned.and_then(Axis::as_front) {
            Some(front) => Ok(Orientation { up, front }),
            None => Err(format!(
                "`{front_axis}` is not a front axis when up is {up}: the front must be one of the four axes across it"
            )),
        }
    }

    /// The file's up axis.
    pub fn up(&self) -> Axis {
        self.up
    }

    /// Turns `mesh` to y up, front +z.
    pub fn apply(&self, mesh: &mut TriMesh) {
        if self.up != Axis::PosY {
            let turn = self.up.up_to_canonical();
            for p in &mut mesh.positions {
                *p = mul(&turn, *p);
            }
        }
        self.front.apply(mesh);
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
            let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
                - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
                + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
            assert_eq!(det, 1.0, "{front}");
            assert_eq!(front.to_string().parse::<Front>().unwrap(), front);
        }
        assert!("+y".parse::<Front>().is_err());
    }

    fn det(m: [[f32; 3]; 3]) -> f32 {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    }

    #[test]
    fn every_up_turns_to_plus_y_and_every_across_front_to_plus_z() {
        use Axis::*;
        let all = [PosX, NegX, PosY, NegY, PosZ, NegZ];
        for up in all {
            let m = up.up_to_canonical();
            assert_eq!(apply(m, up.vector()), [0.0, 1.0, 0.0], "up {up}");
            assert_eq!(det(m), 1.0, "up {up}: a rotation");
            assert_eq!(up.to_string().parse::<Axis>().unwrap(), up);
            for front in all {
                let across = up.vector().iter().zip(front.vector()).all(|(a, b)| a * b == 0.0);
                let o = Orientation::new(up, Some(front));
                assert_eq!(o.is_ok(), across, "up {up} front {front}");
                if let Ok(o) = o {
                    // A mesh of three points on the file's up, front and their cross axes.
                    let u = up.vector();
                    let f = front.vector();
                    let r = [
                        u[1] * f[2] - u[2] * f[1],
                        u[2] * f[0] - u[0] * f[2],
                        u[0] * f[1] - u[1] * f[0],
                    ];
                    let mut mesh = TriMesh { positions: vec![u, f, r], ..Default::default() };
                    o.apply(&mut mesh);
                    // y × z = x: the cross axis lands on +x, the turn being proper.
                    assert_eq!(
                        mesh.positions,
                        vec![[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]],
                        "up {up} front {front}"
                    );
                }
            }
        }
        // Defaults: y up faces +z; z up faces -y (Blender).
        let mut m = TriMesh { positions: vec![[0.0, -1.0, 0.0]], ..Default::default() };
        Orientation::new(PosZ, None).unwrap().apply(&mut m);
        assert_eq!(m.positions[0], [0.0, 0.0, 1.0]);
        assert_eq!(Orientation::new(PosY, None).unwrap(), Orientation::default());
        assert!(
            Orientation::new(PosY, Some(PosY))
                .unwrap_err()
                .contains("not a front axis when up is +y")
        );
    }
}
