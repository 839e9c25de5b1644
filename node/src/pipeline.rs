//! One reconstruction pipeline for the live node, `replay` and `demo`: a decoded frame in,
//! each pyramid level out to every sink as soon as it exists.

use std::time::{Duration, Instant};

use candle_core::{Device, Tensor};
use densepcr_model::net::{CloudFrame, DensePcr};
use densepcr_msgs::std_msgs::Header;
use densepcr_msgs::vision_msgs::{Detection2D, Detection3DArray};

use crate::camera::{Box2, FramePlacement};
use crate::placement::{self, Distance, Placement};

/// A preprocessed frame: the network inputs of one image and where they came from.
#[derive(Debug, Clone, Default)]
pub struct Frame {
    /// Header of the input image (stamp and frame id go onto every level).
    pub header: Header,
    /// Counts frames through this pipeline.
    pub sequence: u64,
    /// One 128×128×3 HWC input (raw 0..255) per object, concatenated: one in the centre and
    /// roi modes, one per chosen detection (maybe none) in the detections mode.
    pub input: Vec<f32>,
    /// The detections mode's objects, in the order of the inputs; `None` in the single-object
    /// modes.
    pub objects: Option<Objects>,
    /// Each object's box in the image (`[u0, v0, u1, v1]` pixels: the crop's square in the
    /// centre mode, the region in the roi mode, the detection's box) and a detection's best
    /// class id, in the order of the inputs: what `cloud_frame:=camera` fits the clouds to.
    pub regions: Vec<(Box2, Option<String>)>,
    /// The decoded image's width and height.
    pub image_size: (u32, u32),
    /// The image's own `frame_id` (before the `frame_id` parameter replaced it).
    pub image_frame_id: String,
    /// `cloud_frame:=camera`: the camera and each object's distance; `None`: the object frame.
    pub placement: Option<FramePlacement>,
}

/// The detections a frame's inputs were cropped from.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Objects {
    /// Each object's index in the input `Detection2DArray` (the clouds' `id` field).
    pub ids: Vec<u32>,
    /// The detections themselves (their `results` and `id` go into the `Detection3DArray`).
    pub detections: Vec<Detection2D>,
}

/// One level of one frame, as handed to the sinks.
#[derive(Debug)]
pub struct Level<'a> {
    /// 0 for the coarsest (1024 points).
    pub index: usize,
    /// Points per object at this level (1024, 4096, 16384 for the paper's model).
    pub size: usize,
    /// Every object's points, object after object (`size` each).
    pub points: &'a [[f32; 3]],
    pub header: &'a Header,
    pub sequence: u64,
    /// Time from the start of this frame's inference to this level.
    pub elapsed: Duration,
    /// The detections mode's objects, in the order of their points.
    pub objects: Option<&'a Objects>,
    /// The detections mode: each point's object id (the clouds' `id` field).
    pub ids: Option<&'a [u32]>,
    /// The frame's 3-D boxes, on the last level published for a detections frame.
    pub boxes: Option<&'a Detection3DArray>,
    /// Placed in the camera's optical frame (`cloud_frame:=camera`), in metres.
    pub placed: bool,
}

impl<'a> Level<'a> {
    /// A level of a single-object frame, as the centre and roi modes make them.
    pub fn single(index: usize, points: &'a [[f32; 3]], header: &'a Header, sequence: u64) -> Self {
        Self {
            index,
            size: points.len(),
            points,
            header,
            sequence,
            elapsed: Duration::ZERO,
            objects: None,
            ids: None,
            boxes: None,
            placed: false,
        }
    }
}

/// Where levels go: DDS, iceoryx2, MCAP, Rerun, a test recorder.
pub trait Sink: Send {
    fn name(&self) -> &str;
    /// Whether anyone consumes this sink now (lazy processing skips frames nobody wants).
    fn active(&self) -> bool {
        true
    }
    fn level(&mut self, level: &Level<'_>) -> anyhow::Result<()>;
}

#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    #[error("frame input has {got} values, the network takes {want} ({objects} × {side}×{side}×3)")]
    BadInput { got: usize, want: usize, side: usize, objects: usize },
    #[error("inference failed: {0}")]
    Model(#[from] candle_core::Error),
}

/// A fixed rigid transform applied to every point before it is published (object frame →
/// a frame the user chooses). Row-major 3×4 `[R | t]`.
pub type Transform = [[f32; 4]; 3];

pub struct Pipeline {
    model: DensePcr,
    sinks: Vec<Box<dyn Sink>>,
    /// Which levels go to the sinks; levels below the finest requested are always computed.
    publish: Vec<bool>,
    transform: Option<Transform>,
    /// From the model's frame to the camera's axes, for placing: none for a viewer-centred
    /// model, the assumed upright front view for an object-centred one.
    rotation: [[f64; 3]; 3],
    /// The frame being processed: each object's placement, found on its coarse cloud and
    /// applied at every level, and the header its placed levels carry.
    placed: Vec<Placement>,
    placed_header: Option<Header>,
    /// Sink failures by sink name (the sink is kept: a full disk must not stop DDS).
    pub sink_errors: Vec<(String, u64)>,
}

impl Pipeline {
    pub fn new(model: DensePcr) -> Self {
        let n = model.config().levels().len();
        let rotation = match model.config().frame {
            CloudFrame::Viewer => placement::IDENTITY,
            CloudFrame::Object => placement::FACING_CAMERA,
        };
        Self {
            model,
            sinks: Vec::new(),
            publish: vec![true; n],
            transform: None,
            rotation,
            placed: Vec::new(),
            placed_header: None,
            sink_errors: Vec::new(),
        }
    }

    pub fn add_sink(&mut self, sink: Box<dyn Sink>) {
        self.sink_errors.push((sink.name().to_owned(), 0));
        self.sinks.push(sink);
    }

    /// Publishes only the levels whose index is in `levels`.
    pub fn set_levels(&mut self, levels: &[usize]) {
        for (i, p) in self.publish.iter_mut().enumerate() {
            *p = levels.contains(&i);
        }
    }

    pub fn set_transform(&mut self, t: Option<Transform>) {
        self.transform = t;
    }

    pub fn model(&self) -> &DensePcr {
        &self.model
    }

    /// Point counts of the levels, coarse to fine.
    pub fn level_sizes(&self) -> Vec<usize> {
        self.model.config().levels()
    }

    /// Whether any sink wants output now.
    pub fn wanted(&self) -> bool {
        self.sinks.iter().any(|s| s.active())
    }

    fn published(&self, index: usize) -> bool {
        self.publish.get(index).copied().unwrap_or(false)
    }

    /// The points of a `[B, N, 3]` level, if level `index` is published (else none: not copied).
    fn points_if_published(
        &self,
        index: usize,
        pts: &Tensor,
    ) -> Result<Vec<[f32; 3]>, PipelineError> {
        if self.published(index) { points_of(pts) } else { Ok(Vec::new()) }
    }

    fn emit(
        &mut self,
        index: usize,
        mut points: Vec<[f32; 3]>,
        frame: &Frame,
        start: Instant,
        last: usize,
    ) -> Result<(), PipelineError> {
        if !self.published(index) {
            return Ok(());
        }
        let size = self.model.config().levels().get(index).copied().unwrap_or(points.len());
        if !self.placed.is_empty() && size > 0 {
            for (object, pl) in points.chunks_mut(size).zip(&self.placed) {
                for p in object {
                    *p = pl.apply(*p);
                }
            }
        }
        if let Some(t) = &self.transform {
            for p in &mut points {
                let [x, y, z] = *p;
                *p = [0, 1, 2].map(|r| t[r][0] * x + t[r][1] * y + t[r][2] * z + t[r][3]);
            }
        }
        let header = self.placed_header.as_ref().unwrap_or(&frame.header);
        // Made once here for every sink that writes them.
        let ids: Option<Vec<u32>> = frame
            .objects
            .as_ref()
            .map(|o| o.ids.iter().flat_map(|&id| std::iter::repeat_n(id, size)).collect());
        let boxes = match (&frame.objects, index == last) {
            (Some(o), true) => {
                Some(crate::detections::detections_3d(header, &o.detections, &points))
            }
            _ => None,
        };
        let level = Level {
            index,
            size,
            points: &points,
            header,
            sequence: frame.sequence,
            elapsed: start.elapsed(),
            objects: frame.objects.as_ref(),
            ids: ids.as_deref(),
            boxes: boxes.as_ref(),
            placed: self.placed_header.is_some(),
        };
        for (sink, errors) in self.sinks.iter_mut().zip(self.sink_errors.iter_mut()) {
            if let Err(e) = sink.level(&level) {
                errors.1 += 1;
                tracing::warn!(sink = sink.name(), "level {index} not delivered: {e:#}");
            }
        }
        Ok(())
    }

    /// Finds each object's placement in the camera frame from its coarse cloud (`frame.placement`
    /// set), or clears the last frame's.
    fn place(&mut self, frame: &Frame, points: &[[f32; 3]]) {
        self.placed.clear();
        self.placed_header = None;
        let Some(fp) = &frame.placement else { return };
        let n = self.model.config().coarse_points;
        for (k, (b, distance)) in fp.objects.iter().enumerate() {
            let cloud = points.get(k * n..(k + 1) * n).unwrap_or_default();
            let pose_known = self.model.config().frame == CloudFrame::Viewer;
            let pl = placement::place(cloud, &self.rotation, pose_known, *b, &fp.camera, *distance)
                .unwrap_or_else(|| {
                    // A degenerate cloud or box: at the box's centre, the prior's distance.
                    let (uc, vc) = ((b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0);
                    let z = match *distance {
                        Distance::Depth(d) => d,
                        Distance::Size(m) => fp.camera.fx * m / (b[2] - b[0]).max(1.0),
                    };
                    Placement {
                        scale: 0.0,
                        rotation: self.rotation,
                        translation: fp.camera.unproject(uc, vc, z),
                    }
                });
            self.placed.push(pl);
        }
        self.placed_header = Some(Header { frame_id: fp.frame_id.clone(), ..frame.header.clone() });
    }

    /// Runs the pyramid on one frame, all its objects in one batch, handing each level to the
    /// sinks before computing the next. A detections frame without objects gives empty levels
    /// (so consumers can tell "nothing seen" from "nothing sent") without running the network.
    pub fn process(&mut self, frame: &Frame) -> Result<(), PipelineError> {
        let side = self.model.config().image_side;
        let objects = frame.objects.as_ref().map_or(1, |o| o.ids.len());
        let want = objects * self.model.config().input_len();
        if frame.input.len() != want {
            return Err(PipelineError::BadInput { got: frame.input.len(), want, side, objects });
        }
        let start = Instant::now();
        let last = self.publish.iter().rposition(|&p| p).unwrap_or(0);
        if objects == 0 {
            self.placed.clear();
            self.placed_header = frame
                .placement
                .as_ref()
                .map(|fp| Header { frame_id: fp.frame_id.clone(), ..frame.header.clone() });
            for index in 0..=last {
                self.emit(index, Vec::new(), frame, start, last)?;
            }
            return Ok(());
        }
        let img = Tensor::from_slice(&frame.input, (objects, side, side, 3), &Device::Cpu)?;
        let mut pts = self.model.coarse(&self.model.encode(&img)?)?;
        // The coarse points are copied out once, for placement and for level 0.
        let coarse = match frame.placement {
            Some(_) => points_of(&pts)?,
            None => self.points_if_published(0, &pts)?,
        };
        self.place(frame, &coarse);
        self.emit(0, coarse, frame, start, last)?;
        for stage in 0..last {
            pts = self.model.densify(stage, &pts)?;
            let points = self.points_if_published(stage + 1, &pts)?;
            self.emit(stage + 1, points, frame, start, last)?;
        }
        Ok(())
    }
}

/// A `[B, N, 3]` tensor's points, object after object.
fn points_of(pts: &Tensor) -> Result<Vec<[f32; 3]>, PipelineError> {
    let flat: Vec<f32> = pts.flatten_all()?.to_vec1()?;
    Ok(flat.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect())
}

#[cfg(test)]
mod tests {
    use std::sync::{Arc, Mutex};

    use candle_core::DType;
    use candle_nn::{VarBuilder, VarMap};
    use densepcr_model::net::Config;

    use super::*;

    /// (level index, points, sequence, frame id) of each level that reached a [`Recorder`].
    type Seen = Arc<Mutex<Vec<(usize, usize, u64, String)>>>;

    /// Records what reaches it, to check order and content of the pipeline's output.
    struct Recorder(Seen, bool);

    impl Sink for Recorder {
        fn name(&self) -> &str {
            "recorder"
        }
        fn active(&self) -> bool {
            self.1
        }
        fn level(&mut self, l: &Level<'_>) -> anyhow::Result<()> {
            if let Ok(mut v) = self.0.lock() {
                v.push((l.index, l.points.len(), l.sequence, l.header.frame_id.clone()));
            }
            Ok(())
        }
    }

    struct Failing;
    impl Sink for Failing {
        fn name(&self) -> &str {
            "failing"
        }
        fn level(&mut self, _: &Level<'_>) -> anyhow::Result<()> {
            anyhow::bail!("disk full")
        }
    }

    fn pipeline() -> Pipeline {
        let vm = VarMap::new();
        let model = DensePcr::new(
            &Config::paper_div(8),
            VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu),
        )
        .expect("model");
        Pipeline::new(model)
    }

    fn frame(seq: u64) -> Frame {
        Frame {
            header: Header { frame_id: "camera".into(), ..Header::default() },
            sequence: seq,
            input: (0..Config::paper_div(8).input_len()).map(|i| (i % 251) as f32).collect(),
            ..Frame::default()
        }
    }

    #[test]
    fn levels_arrive_coarse_to_fine_with_the_frame_header() {
        let mut p = pipeline();
        let seen = Arc::new(Mutex::new(Vec::new()));
        p.add_sink(Box::new(Recorder(seen.clone(), true)));
        p.add_sink(Box::new(Failing));
        p.process(&frame(7)).expect("process");
        let got = seen.lock().expect("lock").clone();
        let want: Vec<(usize, usize, u64, String)> = [1024, 4096, 16384]
            .iter()
            .enumerate()
            .map(|(i, &n)| (i, n, 7, "camera".to_owned()))
            .collect();
        assert_eq!(got, want);
        // The failing sink is counted and did not stop the others.
        assert_eq!(p.sink_errors[1], ("failing".to_owned(), 3));
    }

    #[test]
    fn only_requested_levels_are_published_and_no_more_is_computed() {
        let mut p = pipeline();
        let seen = Arc::new(Mutex::new(Vec::new()));
        p.add_sink(Box::new(Recorder(seen.clone(), true)));
        p.set_levels(&[1]);
        p.process(&frame(1)).expect("process");
        let got: Vec<usize> = seen.lock().expect("lock").iter().map(|r| r.0).collect();
        assert_eq!(got, vec![1]);
    }

    #[test]
    fn lazy_when_no_sink_is_active() {
        let mut p = pipeline();
        assert!(!p.wanted());
        p.add_sink(Box::new(Recorder(Arc::new(Mutex::new(Vec::new())), false)));
        assert!(!p.wanted());
        p.add_sink(Box::new(Recorder(Arc::new(Mutex::new(Vec::new())), true)));
        assert!(p.wanted());
    }

    #[test]
    fn transform_is_applied() {
        let mut p = pipeline();
        let seen = Arc::new(Mutex::new(Vec::<[f32; 3]>::new()));
        struct First(Arc<Mutex<Vec<[f32; 3]>>>);
        impl Sink for First {
            fn name(&self) -> &str {
                "first"
            }
            fn level(&mut self, l: &Level<'_>) -> anyhow::Result<()> {
                if l.index == 0
                    && let Ok(mut v) = self.0.lock()
                {
                    v.push(l.points[0]);
                }
                Ok(())
            }
        }
        p.add_sink(Box::new(First(seen.clone())));
        p.set_levels(&[0]);
        p.process(&frame(0)).expect("plain");
        // Swap x and y, then shift z by 10.
        p.set_transform(Some([[0.0, 1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 10.0]]));
        p.process(&frame(0)).expect("moved");
        let v = seen.lock().expect("lock").clone();
        assert_eq!(v[1], [v[0][1], v[0][0], v[0][2] + 10.0]);
    }

    /// (index, size, points, ids, whether it carries the boxes) of a level.
    type SeenLevel = (usize, usize, Vec<[f32; 3]>, Option<Vec<u32>>, bool);

    /// Every level that reached it, in order.
    struct Levels(Arc<Mutex<Vec<SeenLevel>>>);
    impl Sink for Levels {
        fn name(&self) -> &str {
            "levels"
        }
        fn level(&mut self, l: &Level<'_>) -> anyhow::Result<()> {
            if let Ok(mut v) = self.0.lock() {
                v.push((
                    l.index,
                    l.size,
                    l.points.to_vec(),
                    l.ids.map(<[u32]>::to_vec),
                    l.boxes.is_some(),
                ));
            }
            Ok(())
        }
    }

    #[test]
    fn objects_of_a_frame_go_through_in_one_batch_and_match_single_runs() {
        let mut p = pipeline();
        let seen = Arc::new(Mutex::new(Vec::new()));
        p.add_sink(Box::new(Levels(seen.clone())));
        p.set_levels(&[0, 1]);
        let (a, b) = (frame(1), {
            let mut f = frame(2);
            f.input.iter_mut().for_each(|v| *v = 255.0 - *v);
            f
        });
        p.process(&a).expect("a");
        p.process(&b).expect("b");
        let batch = Frame {
            input: [a.input.clone(), b.input.clone()].concat(),
            objects: Some(Objects { ids: vec![4, 9], detections: vec![Default::default(); 2] }),
            ..frame(3)
        };
        p.process(&batch).expect("batch");
        let got = seen.lock().expect("lock").clone();
        assert_eq!(got.len(), 6);
        for level in 0..2 {
            let (single_a, single_b, both) = (&got[level], &got[2 + level], &got[4 + level]);
            let n = single_a.1;
            assert_eq!((both.0, both.1, both.2.len()), (level, n, 2 * n));
            // Batched and single inference agree to rounding (the same kernels, other blocking).
            for (x, y) in both.2.iter().zip(single_a.2.iter().chain(&single_b.2)) {
                for k in 0..3 {
                    assert!((x[k] - y[k]).abs() < 1e-4, "level {level}: {x:?} vs {y:?}");
                }
            }
            let ids = both.3.clone().expect("ids");
            assert_eq!((ids[0], ids[n - 1], ids[n], ids[2 * n - 1]), (4, 4, 9, 9));
            assert_eq!(single_a.3, None);
            assert_eq!(both.4, level == 1);
        }
    }

    #[test]
    fn a_detections_frame_without_objects_gives_empty_levels() {
        let mut p = pipeline();
        let seen = Arc::new(Mutex::new(Vec::new()));
        p.add_sink(Box::new(Levels(seen.clone())));
        let empty = Frame { input: vec![], objects: Some(Objects::default()), ..frame(5) };
        p.process(&empty).expect("empty");
        let got = seen.lock().expect("lock").clone();
        let shape: Vec<(usize, usize, usize, bool)> =
            got.iter().map(|l| (l.0, l.1, l.2.len(), l.4)).collect();
        assert_eq!(shape, [(0, 1024, 0, false), (1, 4096, 0, false), (2, 16384, 0, true)]);
    }

    #[test]
    fn bad_input_is_an_error() {
        let mut p = pipeline();
        let mut f = frame(0);
        f.input.truncate(10);
        assert!(matches!(p.process(&f), Err(PipelineError::BadInput { got: 10, .. })));
    }
}
