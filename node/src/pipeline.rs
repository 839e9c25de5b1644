//! One reconstruction pipeline for the live node, `replay` and `demo`: a decoded frame in,
//! each pyramid level out to every sink as soon as it exists.

use std::time::{Duration, Instant};

use candle_core::{Device, Tensor};
use densepcr_model::net::DensePcr;
use densepcr_msgs::std_msgs::Header;

/// A preprocessed frame: the network input of one image and where it came from.
#[derive(Debug, Clone)]
pub struct Frame {
    /// Header of the input image (stamp and frame id go onto every level).
    pub header: Header,
    /// Counts frames through this pipeline.
    pub sequence: u64,
    /// 128×128×3 HWC, raw 0..255.
    pub input: Vec<f32>,
}

/// One level of one frame, as handed to the sinks.
#[derive(Debug)]
pub struct Level<'a> {
    /// 0 for the coarsest (1024 points).
    pub index: usize,
    pub points: &'a [[f32; 3]],
    pub header: &'a Header,
    pub sequence: u64,
    /// Time from the start of this frame's inference to this level.
    pub elapsed: Duration,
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
    #[error("frame input has {got} values, the network takes {want} ({side}×{side}×3)")]
    BadInput { got: usize, want: usize, side: usize },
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
    /// Sink failures by sink name (the sink is kept: a full disk must not stop DDS).
    pub sink_errors: Vec<(String, u64)>,
}

impl Pipeline {
    pub fn new(model: DensePcr) -> Self {
        let n = model.config().levels().len();
        Self {
            model,
            sinks: Vec::new(),
            publish: vec![true; n],
            transform: None,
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

    fn emit(
        &mut self,
        index: usize,
        pts: &Tensor,
        frame: &Frame,
        start: Instant,
    ) -> Result<(), PipelineError> {
        if !self.publish.get(index).copied().unwrap_or(false) {
            return Ok(());
        }
        let flat: Vec<f32> = pts.flatten_all()?.to_vec1()?;
        let mut points: Vec<[f32; 3]> = flat.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect();
        if let Some(t) = &self.transform {
            for p in &mut points {
                let [x, y, z] = *p;
                *p = [0, 1, 2].map(|r| t[r][0] * x + t[r][1] * y + t[r][2] * z + t[r][3]);
            }
        }
        let level = Level {
            index,
            points: &points,
            header: &frame.header,
            sequence: frame.sequence,
            elapsed: start.elapsed(),
        };
        for (sink, errors) in self.sinks.iter_mut().zip(self.sink_errors.iter_mut()) {
            if let Err(e) = sink.level(&level) {
                errors.1 += 1;
                tracing::warn!(sink = sink.name(), "level {index} not delivered: {e:#}");
            }
        }
        Ok(())
    }

    /// Runs the pyramid on one frame, handing each level to the sinks before computing the next.
    pub fn process(&mut self, frame: &Frame) -> Result<(), PipelineError> {
        let side = self.model.config().image_side;
        if frame.input.len() != self.model.config().input_len() {
            return Err(PipelineError::BadInput {
                got: frame.input.len(),
                want: self.model.config().input_len(),
                side,
            });
        }
        let start = Instant::now();
        let img = Tensor::from_slice(&frame.input, (1, side, side, 3), &Device::Cpu)?;
        let last = self.publish.iter().rposition(|&p| p).unwrap_or(0);
        let mut pts = self.model.coarse(&self.model.encode(&img)?)?;
        self.emit(0, &pts, frame, start)?;
        for stage in 0..last {
            pts = self.model.densify(stage, &pts)?;
            self.emit(stage + 1, &pts, frame, start)?;
        }
        Ok(())
    }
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

    #[test]
    fn bad_input_is_an_error() {
        let mut p = pipeline();
        let mut f = frame(0);
        f.input.truncate(10);
        assert!(matches!(p.process(&f), Err(PipelineError::BadInput { got: 10, .. })));
    }
}
