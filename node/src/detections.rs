//! Detections in (`input:=detections`): which boxes of a `vision_msgs/Detection2DArray` become
//! objects, the square crop each one gets, and the `Detection3DArray` that answers them.
//!
//! A detector's box is tight around the object; the network was trained on renders where the
//! object fills most of a square with a white border, so each box grows by `margin` on every
//! side and becomes the square of its longer side, centred on the box. Squares that reach past
//! the image are padded white, as the `roi` path pads.

use densepcr_msgs::geometry_msgs::{Point, Pose, Quaternion, Vector3};
use densepcr_msgs::preprocess::Crop;
use densepcr_msgs::std_msgs::Header;
use densepcr_msgs::vision_msgs::{BoundingBox3D, Detection2D, Detection3D, Detection3DArray};

/// The node's parameters that choose and crop detections.
#[derive(Debug, Clone, PartialEq)]
pub struct DetectionSettings {
    /// `detection_margin`: added on each side, as a fraction of the box's longer side.
    pub margin: f64,
    /// `max_detections`: the largest boxes are kept.
    pub max_detections: usize,
    /// `min_detection_size`: boxes whose shorter side is smaller (pixels) are skipped.
    pub min_size: f64,
    /// `detection_classes`: when not empty, only detections whose best hypothesis has one of
    /// these class ids.
    pub classes: Vec<String>,
}

impl Default for DetectionSettings {
    fn default() -> Self {
        Self { margin: 0.1, max_detections: 8, min_size: 8.0, classes: Vec::new() }
    }
}

/// Why a detection was not reconstructed (counted in `/diagnostics`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Skip {
    /// A centre or size that is not a finite number, or a size ≤ 0.
    Invalid,
    /// Shorter side below `min_detection_size`.
    Small,
    /// Not one of `detection_classes`.
    Class,
    /// The box does not overlap the image.
    Outside,
    /// Beyond `max_detections` (smaller than the ones kept).
    OverLimit,
}

impl Skip {
    pub const ALL: [Skip; 5] =
        [Skip::Invalid, Skip::Small, Skip::Class, Skip::Outside, Skip::OverLimit];

    /// The label in `/diagnostics`.
    pub fn label(self) -> &'static str {
        match self {
            Skip::Invalid => "invalid_box",
            Skip::Small => "small_box",
            Skip::Class => "other_class",
            Skip::Outside => "box_outside_image",
            Skip::OverLimit => "over_max_detections",
        }
    }
}

/// A detection chosen for reconstruction.
#[derive(Debug, Clone, PartialEq)]
pub struct Selected {
    /// Its index in the input array: the `id` field of its points.
    pub index: u32,
    /// The square the network sees.
    pub crop: Crop,
}

/// What [`plan`] made of one array: the chosen detections in array order, and the others.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Plan {
    pub selected: Vec<Selected>,
    pub skipped: Vec<(u32, Skip)>,
}

/// The largest square side accepted, in multiples of the image's longer side: a box far larger
/// than the image is a broken detection, and the side must fit a `u32`.
const MAX_SIDE_IN_IMAGES: f64 = 8.0;

/// The axis-aligned extent (width, height) of a box rotated by `theta`.
fn aligned_size(size_x: f64, size_y: f64, theta: f64) -> (f64, f64) {
    let (s, c) = theta.sin_cos();
    ((size_x * c).abs() + (size_y * s).abs(), (size_x * s).abs() + (size_y * c).abs())
}

/// The class of the highest-scoring hypothesis (the first on ties), if any.
fn best_class(d: &Detection2D) -> Option<&str> {
    d.results
        .iter()
        .reduce(|a, b| if b.hypothesis.score > a.hypothesis.score { b } else { a })
        .map(|r| r.hypothesis.class_id.as_str())
}

/// Chooses and crops the detections of a `width`×`height` image.
pub fn plan(detections: &[Detection2D], width: u32, height: u32, s: &DetectionSettings) -> Plan {
    let mut plan = Plan::default();
    let (w, h) = (f64::from(width), f64::from(height));
    let max_side = MAX_SIDE_IN_IMAGES * w.max(h);
    let mut candidates = Vec::new();
    for (i, d) in detections.iter().enumerate() {
        let Ok(index) = u32::try_from(i) else { break };
        let b = &d.bbox;
        let (cx, cy) = (b.center.position.x, b.center.position.y);
        let theta = if b.center.theta.is_finite() { b.center.theta } else { f64::NAN };
        let (bw, bh) = aligned_size(b.size_x, b.size_y, theta);
        let valid =
            [cx, cy, bw, bh].iter().all(|v| v.is_finite()) && b.size_x > 0.0 && b.size_y > 0.0;
        let side = bw.max(bh) * (1.0 + 2.0 * s.margin.max(0.0));
        let skip = if !(valid && side.is_finite() && side <= max_side) {
            Some(Skip::Invalid)
        } else if bw.min(bh) < s.min_size {
            Some(Skip::Small)
        } else if !s.classes.is_empty()
            && !best_class(d).is_some_and(|c| s.classes.iter().any(|k| k == c))
        {
            Some(Skip::Class)
        } else if cx + bw / 2.0 <= 0.0
            || cy + bh / 2.0 <= 0.0
            || cx - bw / 2.0 >= w
            || cy - bh / 2.0 >= h
        {
            Some(Skip::Outside)
        } else {
            None
        };
        match skip {
            Some(k) => plan.skipped.push((index, k)),
            None => {
                // Bounded above by `max_side`, so the casts cannot saturate.
                let side_px = side.ceil().max(1.0);
                let crop = Crop::Square {
                    x0: (cx - side_px / 2.0).round() as i64,
                    y0: (cy - side_px / 2.0).round() as i64,
                    side: side_px as u32,
                };
                candidates.push((bw * bh, Selected { index, crop }));
            }
        }
    }
    // Largest first; the array order breaks ties, so the choice is deterministic.
    candidates.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.index.cmp(&b.1.index)));
    for (k, (_, sel)) in candidates.into_iter().enumerate() {
        if k < s.max_detections {
            plan.selected.push(sel);
        } else {
            plan.skipped.push((sel.index, Skip::OverLimit));
        }
    }
    plan.selected.sort_by_key(|sel| sel.index);
    plan.skipped.sort();
    plan
}

/// The axis-aligned box of `points` in their own frame (identity orientation); an empty cloud
/// gives a zero box at the origin.
pub fn box_of(points: &[[f32; 3]]) -> BoundingBox3D {
    let finite = points.iter().filter(|p| p.iter().all(|v| v.is_finite()));
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in finite {
        for k in 0..3 {
            lo[k] = lo[k].min(f64::from(p[k]));
            hi[k] = hi[k].max(f64::from(p[k]));
        }
    }
    if lo[0] > hi[0] {
        return BoundingBox3D::default();
    }
    let mid = |k: usize| (lo[k] + hi[k]) / 2.0;
    BoundingBox3D {
        center: Pose {
            position: Point { x: mid(0), y: mid(1), z: mid(2) },
            orientation: Quaternion::default(),
        },
        size: Vector3 { x: hi[0] - lo[0], y: hi[1] - lo[1], z: hi[2] - lo[2] },
    }
}

/// The answer to one frame: per object, the input detection's `results` and `id` with the box
/// of its cloud. `clouds` holds every object's points, object after object, in the order of
/// `objects`.
pub fn detections_3d(
    header: &Header,
    objects: &[Detection2D],
    clouds: &[[f32; 3]],
) -> Detection3DArray {
    let per = if objects.is_empty() { 0 } else { clouds.len() / objects.len() };
    let detections = objects
        .iter()
        .enumerate()
        .map(|(k, d)| Detection3D {
            header: header.clone(),
            results: d.results.clone(),
            bbox: box_of(clouds.get(k * per..(k + 1) * per).unwrap_or_default()),
            id: d.id.clone(),
        })
        .collect();
    Detection3DArray { header: header.clone(), detections }
}

#[cfg(test)]
#[allow(clippy::expect_used, clippy::unwrap_used)] // test code: a panic is a failed test
mod tests {
    use densepcr_msgs::preprocess::square_region;
    use densepcr_msgs::vision_msgs::{
        BoundingBox2D, ObjectHypothesis, ObjectHypothesisWithPose, Point2D, Pose2D,
    };
    use proptest::prelude::*;

    use super::*;

    fn det(cx: f64, cy: f64, w: f64, h: f64, class: &str) -> Detection2D {
        Detection2D {
            bbox: BoundingBox2D {
                center: Pose2D { position: Point2D { x: cx, y: cy }, theta: 0.0 },
                size_x: w,
                size_y: h,
            },
            results: vec![ObjectHypothesisWithPose {
                hypothesis: ObjectHypothesis { class_id: class.into(), score: 0.9 },
                ..Default::default()
            }],
            ..Default::default()
        }
    }

    fn square(c: Crop) -> (i64, i64, u32) {
        match c {
            Crop::Square { x0, y0, side } => (x0, y0, side),
            other => panic!("not a square: {other:?}"),
        }
    }

    #[test]
    fn a_box_becomes_the_square_of_its_longer_side_with_the_margin() {
        let s = DetectionSettings { margin: 0.25, ..DetectionSettings::default() };
        let p = plan(&[det(100.0, 60.0, 40.0, 20.0, "chair")], 320, 240, &s);
        assert_eq!(p.skipped, []);
        // 40 × 1.5 = 60, centred on (100, 60).
        assert_eq!(square(p.selected[0].crop), (70, 30, 60));
        // Near the corner the square reaches outside (padded white later), centred still.
        let p = plan(&[det(5.0, 5.0, 20.0, 20.0, "x")], 320, 240, &s);
        assert_eq!(square(p.selected[0].crop), (-10, -10, 30));
    }

    #[test]
    fn filters_and_the_largest_first_limit() {
        let dets = [
            det(50.0, 50.0, 30.0, 30.0, "chair"),     // 0: kept
            det(f64::NAN, 50.0, 30.0, 30.0, "chair"), // 1: invalid
            det(50.0, 50.0, 4.0, 90.0, "chair"),      // 2: small (4 < 8)
            det(150.0, 50.0, 60.0, 60.0, "table"),    // 3: other class
            det(-100.0, 50.0, 30.0, 30.0, "chair"),   // 4: outside
            det(200.0, 100.0, 80.0, 80.0, "chair"),   // 5: kept (largest)
            det(250.0, 100.0, 20.0, 20.0, "chair"),   // 6: over the limit (smallest)
            det(50.0, 50.0, -3.0, 30.0, "chair"),     // 7: invalid
            det(50.0, 50.0, 1e300, 1e300, "chair"),   // 8: invalid (larger than 8 images)
        ];
        let s = DetectionSettings {
            max_detections: 2,
            classes: vec!["chair".into()],
            ..DetectionSettings::default()
        };
        let p = plan(&dets, 320, 240, &s);
        let kept: Vec<u32> = p.selected.iter().map(|s| s.index).collect();
        assert_eq!(kept, [0, 5]);
        assert_eq!(
            p.skipped,
            [
                (1, Skip::Invalid),
                (2, Skip::Small),
                (3, Skip::Class),
                (4, Skip::Outside),
                (6, Skip::OverLimit),
                (7, Skip::Invalid),
                (8, Skip::Invalid)
            ]
        );
        // Without a class list, the table is kept, and is larger than box 0.
        let p = plan(&dets, 320, 240, &DetectionSettings { classes: vec![], ..s });
        let kept: Vec<u32> = p.selected.iter().map(|s| s.index).collect();
        assert_eq!(kept, [3, 5]);
    }

    #[test]
    fn a_rotated_box_takes_its_axis_aligned_extent() {
        let mut d = det(100.0, 100.0, 40.0, 10.0, "x");
        d.bbox.center.theta = std::f64::consts::FRAC_PI_2;
        let s = DetectionSettings { margin: 0.0, min_size: 0.0, ..DetectionSettings::default() };
        let (x0, y0, side) = square(plan(&[d], 320, 240, &s).selected[0].crop);
        assert_eq!((x0, y0, side), (80, 80, 40));
    }

    #[test]
    fn three_d_boxes_copy_results_and_id_and_bound_each_cloud() {
        let mut a = det(0.0, 0.0, 1.0, 1.0, "chair");
        a.id = "track-3".into();
        let b = det(0.0, 0.0, 1.0, 1.0, "table");
        let clouds = [[0.0, 0.0, 0.0], [1.0, 2.0, -1.0], [5.0, 5.0, 5.0], [7.0, 5.0, 6.0]];
        let h = Header { frame_id: "cam".into(), ..Header::default() };
        let out = detections_3d(&h, &[a.clone(), b], &clouds);
        assert_eq!(out.header, h);
        assert_eq!(out.detections.len(), 2);
        assert_eq!(out.detections[0].id, "track-3");
        assert_eq!(out.detections[0].results, a.results);
        let b0 = out.detections[0].bbox;
        assert_eq!(
            (b0.center.position.x, b0.center.position.y, b0.center.position.z),
            (0.5, 1.0, -0.5)
        );
        assert_eq!((b0.size.x, b0.size.y, b0.size.z), (1.0, 2.0, 1.0));
        assert_eq!(b0.center.orientation, Quaternion::default());
        let b1 = out.detections[1].bbox;
        assert_eq!((b1.center.position.x, b1.size.x, b1.size.z), (6.0, 2.0, 1.0));
        assert!(detections_3d(&h, &[], &[]).detections.is_empty());
        assert_eq!(box_of(&[]), BoundingBox3D::default());
        assert_eq!(box_of(&[[f32::NAN, 0.0, 0.0]]), BoundingBox3D::default());
    }

    proptest! {
        /// Whatever a detector sends, planning never panics, every detection is either chosen
        /// or skipped exactly once, and every chosen square overlaps the image (so the crop
        /// accepts it) and contains the box.
        #[test]
        fn any_box_is_chosen_or_skipped_once(
            boxes in prop::collection::vec(
                (prop_oneof![-1e4f64..1e4, Just(f64::NAN), Just(f64::INFINITY)],
                 -1e4f64..1e4, -10f64..2e3, -10f64..2e3, -4f64..4.0), 0..12),
            margin in 0f64..1.0, max in 0usize..6,
        ) {
            let dets: Vec<Detection2D> = boxes.iter().map(|&(cx, cy, w, h, th)| {
                let mut d = det(cx, cy, w, h, "c");
                d.bbox.center.theta = th;
                d
            }).collect();
            let s = DetectionSettings { margin, max_detections: max, ..DetectionSettings::default() };
            let p = plan(&dets, 640, 480, &s);
            prop_assert!(p.selected.len() <= max);
            let mut seen: Vec<u32> = p.selected.iter().map(|s| s.index).chain(p.skipped.iter().map(|s| s.0)).collect();
            seen.sort_unstable();
            prop_assert_eq!(seen, (0..dets.len() as u32).collect::<Vec<_>>());
            for sel in &p.selected {
                let (x0, y0, side) = square_region(640, 480, sel.crop).expect("overlaps the image");
                let b = &dets[sel.index as usize].bbox;
                let (bw, bh) = aligned_size(b.size_x, b.size_y, b.center.theta);
                let (cx, cy) = (b.center.position.x, b.center.position.y);
                prop_assert!(x0 as f64 <= cx - bw / 2.0 + 1.0 && (x0 + i64::from(side)) as f64 >= cx + bw / 2.0 - 1.0);
                prop_assert!(y0 as f64 <= cy - bh / 2.0 + 1.0 && (y0 + i64::from(side)) as f64 >= cy + bh / 2.0 - 1.0);
            }
        }
    }
}
