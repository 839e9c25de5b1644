//! Recording the pipeline into a rosbag2 MCAP bag: the input images and every output level,
//! for `densepcr replay` now and the node's `-p record:=OUT.mcap` later.
//!
//! One [`McapRecorder`] owns the writer; [`McapRecorder::sink`] hands the pipeline a [`Sink`]
//! that writes each level as `sensor_msgs/PointCloud2` on its topic (header from the input
//! image). Log times are the wall clock, or for offline replay the input message's own log
//! time ([`McapRecorder::set_log_time`]) so that the output does not depend on when it ran.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::{Arc, Mutex, MutexGuard};

use anyhow::{Context as _, anyhow, bail};
use densepcr_bags::qos::Qos;
use densepcr_bags::write::{TopicId, WriteSummary};
use densepcr_bags::{BagMessage, BagWriter, Kind, WriterOptions};
use densepcr_msgs::cloud::{to_point_cloud2, to_point_cloud2_with_ids};

use crate::pipeline::{Level, Sink};

struct Inner {
    writer: Option<BagWriter>,
    /// Topic of each level, coarse to fine.
    levels: Vec<TopicId>,
    inputs: BTreeMap<String, TopicId>,
    /// The detections mode's `Detection3DArray` topic (name, then id once written).
    boxes: Option<(String, Option<TopicId>)>,
    /// QoS the outputs are offered with.
    cloud_qos: Qos,
    log_time: Option<u64>,
    /// Why recording stopped (a failed write: disk full, I/O error); then every write is a no-op.
    stopped: Option<String>,
}

impl Inner {
    /// A write failed: the open chunk is lost and the writer's state is unknown, so recording
    /// stops here. Dropping the writer pushes out what it can; the chunks already on disk stay
    /// readable and `densepcr bag recover` makes a valid bag of them.
    fn stop(&mut self, e: densepcr_bags::write::WriteError) -> anyhow::Error {
        // The whole chain: the OS error ("No space left on device") sits at its end.
        let mut reason = e.to_string();
        let mut source = std::error::Error::source(&e);
        while let Some(s) = source {
            let text = s.to_string();
            if !reason.contains(&text) {
                reason = format!("{reason}: {text}");
            }
            source = s.source();
        }
        self.writer = None;
        self.stopped = Some(reason.clone());
        anyhow!(
            "recording stopped: {reason} (the bag keeps every complete chunk; `densepcr bag recover` repairs it)"
        )
    }

    /// Writes one message; a failure stops recording ([`Inner::stop`]).
    fn write<M: BagMessage>(
        &mut self,
        topic: TopicId,
        msg: &M,
        log_time: u64,
    ) -> anyhow::Result<()> {
        let w = self.writer.as_mut().ok_or_else(|| anyhow!("recorder already finished"))?;
        match w.write(topic, msg, log_time) {
            Ok(()) => Ok(()),
            Err(e) => Err(self.stop(e)),
        }
    }
}

/// A bag being recorded; cheap to clone (all clones write into the same file).
#[derive(Clone)]
pub struct McapRecorder {
    inner: Arc<Mutex<Inner>>,
}

fn wall_clock_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
        .unwrap_or(0)
}

impl McapRecorder {
    /// A new bag at `path` with one `PointCloud2` topic per level (`level_topics`, coarse to
    /// fine, offered with `cloud_qos`).
    pub fn create(
        path: &Path,
        options: WriterOptions,
        level_topics: &[String],
        cloud_qos: Qos,
    ) -> anyhow::Result<Self> {
        let mut writer = BagWriter::create(path, options)
            .with_context(|| format!("creating {}", path.display()))?;
        let mut levels = Vec::with_capacity(level_topics.len());
        for t in level_topics {
            levels.push(writer.add_topic(t, Kind::PointCloud2, &[cloud_qos])?);
        }
        Ok(Self {
            inner: Arc::new(Mutex::new(Inner {
                writer: Some(writer),
                levels,
                inputs: BTreeMap::new(),
                boxes: None,
                cloud_qos,
                log_time: None,
                stopped: None,
            })),
        })
    }

    fn lock(&self) -> MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Also records each detections frame's `Detection3DArray` on `topic`, after its last level.
    pub fn set_boxes_topic(&self, topic: &str) {
        self.lock().boxes = Some((topic.to_owned(), None));
    }

    /// Log time of what is written next: `Some` fixes it (replay), `None` is the wall clock.
    pub fn set_log_time(&self, ns: Option<u64>) {
        self.lock().log_time = ns;
    }

    /// Why recording stopped, once a write has failed.
    pub fn stopped(&self) -> Option<String> {
        self.lock().stopped.clone()
    }

    /// Records an input message (an image, camera info …) on `topic`, offered with `qos`.
    /// After a failed write (see [`McapRecorder::stopped`]) it does nothing.
    pub fn record_input<M: BagMessage>(
        &self,
        topic: &str,
        msg: &M,
        qos: &[Qos],
    ) -> anyhow::Result<()> {
        let mut g = self.lock();
        let inner = &mut *g;
        if inner.stopped.is_some() {
            return Ok(());
        }
        let w = inner.writer.as_mut().ok_or_else(|| anyhow!("recorder already finished"))?;
        let id = match inner.inputs.get(topic) {
            Some(&id) => id,
            None => {
                let id = w.add_topic(topic, M::KIND, qos)?;
                inner.inputs.insert(topic.to_owned(), id);
                id
            }
        };
        let t = inner.log_time.unwrap_or_else(wall_clock_ns);
        inner.write(id, msg, t)
    }

    /// A pipeline sink writing into this bag.
    pub fn sink(&self) -> Box<dyn Sink> {
        Box::new(McapSink { recorder: self.clone() })
    }

    /// Pushes what is recorded so far to disk (closes the open chunk).
    pub fn flush(&self) -> anyhow::Result<()> {
        if let Some(w) = self.lock().writer.as_mut() {
            w.flush()?;
        }
        Ok(())
    }

    /// Writes the summary and closes the file; later writes fail.
    pub fn finish(&self) -> anyhow::Result<WriteSummary> {
        let mut g = self.lock();
        if let Some(reason) = &g.stopped {
            bail!(
                "recording had stopped: {reason}; `densepcr bag recover` saves what the bag holds"
            );
        }
        let w = g.writer.take().ok_or_else(|| anyhow!("recorder already finished"))?;
        Ok(w.finish()?)
    }
}

/// The [`Sink`] side of a [`McapRecorder`].
pub struct McapSink {
    recorder: McapRecorder,
}

impl Sink for McapSink {
    fn name(&self) -> &str {
        "mcap"
    }

    fn level(&mut self, level: &Level<'_>) -> anyhow::Result<()> {
        let mut g = self.recorder.lock();
        let inner = &mut *g;
        let Some(&topic) = inner.levels.get(level.index) else {
            bail!("no bag topic for level {}", level.index);
        };
        if inner.stopped.is_some() {
            return Ok(());
        }
        let t = inner.log_time.unwrap_or_else(wall_clock_ns);
        let cloud = match level.ids {
            Some(ids) => to_point_cloud2_with_ids(level.points, ids, level.header.clone())?,
            None => to_point_cloud2(level.points, level.header.clone())?,
        };
        inner.write(topic, &cloud, t)?;
        if let (Some(boxes), Some((name, id))) = (level.boxes, inner.boxes.clone()) {
            let id = match id {
                Some(id) => id,
                None => {
                    let w = inner
                        .writer
                        .as_mut()
                        .ok_or_else(|| anyhow!("recorder already finished"))?;
                    let id = w.add_topic(&name, Kind::Detection3DArray, &[inner.cloud_qos])?;
                    inner.boxes = Some((name, Some(id)));
                    id
                }
            };
            inner.write(id, boxes, t)?;
        }
        Ok(())
    }
}
