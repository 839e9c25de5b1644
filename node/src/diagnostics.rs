//! What the node counts while it runs, and the `/diagnostics` status it makes of it, named
//! `densepcr: reconstruction` as diagnostic_updater names tasks (`"<node>: <task>"`).
//!
//! Latency is reported the diagnostic_updater `TimeStampStatus` way: now − header.stamp of what
//! was published, per level, over the last period (p50 and max), plus the inference time alone.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use densepcr_model::metrics::percentile;
use densepcr_msgs::builtin_interfaces::Time;
use densepcr_msgs::diagnostic_msgs::{DiagnosticArray, DiagnosticStatus, KeyValue};
use densepcr_msgs::std_msgs::Header;

/// Per-level numbers of one reporting window and in total.
#[derive(Debug, Clone, Default)]
pub struct LevelStats {
    pub points: usize,
    pub published: u64,
    /// now − header.stamp at publication, ms, this window.
    pub stamp_delay_ms: Vec<f64>,
    /// Inference time from frame start to this level, ms, this window.
    pub compute_ms: Vec<f64>,
    /// Subscribers of this level's topic in the DDS graph; `None` when the level is not published.
    pub subscribers: Option<usize>,
}

/// `cloud_frame:=camera`'s numbers, in total: objects placed by distance source, and frames
/// left in the object frame by reason.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct PlacementStats {
    /// `depth` or `size_prior` → objects.
    pub placed: BTreeMap<&'static str, u64>,
    /// `no_camera_info`, `camera_info_size_mismatch`, … → frames.
    pub not_placed: BTreeMap<&'static str, u64>,
    /// The source of the last placed object.
    pub last_source: Option<&'static str>,
}

/// The detections mode's numbers, in total.
#[derive(Debug, Clone, Default)]
pub struct DetectionStats {
    /// Images paired with their detections (frames made).
    pub frames: u64,
    /// Objects reconstructed.
    pub objects: u64,
    /// Detections not reconstructed, by reason (`Skip::label`).
    pub skipped: BTreeMap<&'static str, u64>,
    /// The pairing's counts: paired, unpaired, late, dropped per input.
    pub sync: crate::sync::SyncCounts,
}

#[derive(Debug, Clone)]
pub struct Stats {
    pub model: String,
    pub input_topic: String,
    pub frames_in: u64,
    /// Frames replaced in the mailbox before inference took them (newest-frame policy).
    pub dropped: u64,
    /// Frames not processed because nothing consumed the output (lazy).
    pub skipped_lazy: u64,
    pub processed: u64,
    pub rejected: BTreeMap<&'static str, u64>,
    pub sink_errors: BTreeMap<String, u64>,
    pub inference_errors: u64,
    pub levels: Vec<LevelStats>,
    /// What last went wrong, for the status message.
    pub last_problem: Option<String>,
    /// Publishers of the input topic in the DDS graph (`None` until first looked up).
    pub image_publishers: Option<usize>,
    /// Times the input topic went from some publishers to none (a camera lost).
    pub publisher_losses: u64,
    /// `Some(status)` when recording: `recording to PATH` or why it stopped.
    pub recording: Option<Result<String, String>>,
    /// `Some` in the detections mode.
    pub detections: Option<DetectionStats>,
    /// `Some` with `cloud_frame:=camera`.
    pub placement: Option<PlacementStats>,
    window_start: Instant,
    window_frames_in: u64,
    window_rejected: u64,
    last_input: Option<Instant>,
}

/// now − `stamp` in ms (negative when the stamp is in the future).
pub fn stamp_delay_ms(stamp: &Time, now: &Time) -> f64 {
    (now.as_nanos() - stamp.as_nanos()) as f64 / 1e6
}

fn ms(v: Option<f64>) -> String {
    v.map_or_else(|| "-".into(), |x| format!("{x:.1}"))
}

impl Stats {
    pub fn new(model: &str, input_topic: &str, level_sizes: &[usize]) -> Self {
        Self {
            model: model.into(),
            input_topic: input_topic.into(),
            frames_in: 0,
            dropped: 0,
            skipped_lazy: 0,
            processed: 0,
            rejected: BTreeMap::new(),
            sink_errors: BTreeMap::new(),
            inference_errors: 0,
            levels: level_sizes
                .iter()
                .map(|&points| LevelStats { points, ..LevelStats::default() })
                .collect(),
            last_problem: None,
            image_publishers: None,
            publisher_losses: 0,
            recording: None,
            detections: None,
            placement: None,
            window_start: Instant::now(),
            window_frames_in: 0,
            window_rejected: 0,
            last_input: None,
        }
    }

    pub fn frame_in(&mut self) {
        self.frames_in += 1;
        self.window_frames_in += 1;
        self.last_input = Some(Instant::now());
    }

    pub fn reject(&mut self, reason: &'static str, detail: &str) {
        self.frame_in();
        *self.rejected.entry(reason).or_default() += 1;
        self.window_rejected += 1;
        self.last_problem = Some(format!("rejected input: {detail}"));
    }

    pub fn level(&mut self, index: usize, header: &Header, compute: Duration, now: &Time) {
        if let Some(l) = self.levels.get_mut(index) {
            l.published += 1;
            l.stamp_delay_ms.push(stamp_delay_ms(&header.stamp, now));
            l.compute_ms.push(compute.as_secs_f64() * 1e3);
        }
    }

    /// Records the matched peers the DDS graph shows now: publishers of the input topic and
    /// subscribers per published level (by point count). Returns a line for the log when
    /// something appeared or went away.
    pub fn set_graph(
        &mut self,
        image_publishers: usize,
        level_subscribers: &[(usize, usize)],
    ) -> Option<String> {
        let mut changes = Vec::new();
        match self.image_publishers {
            Some(before) if before != image_publishers => {
                if image_publishers == 0 {
                    self.publisher_losses += 1;
                    changes.push(format!(
                        "{}: every publisher is gone (was {before}); waiting for it to return",
                        self.input_topic
                    ));
                } else {
                    changes.push(format!(
                        "{}: {image_publishers} publisher(s), was {before}",
                        self.input_topic
                    ));
                }
            }
            None if image_publishers > 0 => {
                changes.push(format!("{}: {image_publishers} publisher(s)", self.input_topic))
            }
            _ => {}
        }
        self.image_publishers = Some(image_publishers);
        for &(points, n) in level_subscribers {
            if let Some(l) = self.levels.iter_mut().find(|l| l.points == points) {
                if let Some(before) = l.subscribers
                    && before != n
                {
                    changes.push(format!("points_{points}: {n} subscriber(s), was {before}"));
                }
                l.subscribers = Some(n);
            }
        }
        (!changes.is_empty()).then(|| changes.join("; "))
    }

    /// The status of the window since the last call; starts a new window.
    pub fn report(&mut self, node_name: &str, now: Time) -> DiagnosticArray {
        let secs = self.window_start.elapsed().as_secs_f64().max(1e-3);
        let rate = self.window_frames_in as f64 / secs;
        let mut values = vec![
            KeyValue::new("model", &self.model),
            KeyValue::new("input topic", &self.input_topic),
            KeyValue::new("input rate (Hz)", format!("{rate:.2}")),
            KeyValue::new("frames in", self.frames_in),
            KeyValue::new("frames processed", self.processed),
            KeyValue::new("frames dropped (newest-frame policy)", self.dropped),
            KeyValue::new("frames skipped (no consumer)", self.skipped_lazy),
            KeyValue::new("inputs rejected", self.rejected.values().sum::<u64>()),
        ];
        if let Some(n) = self.image_publishers {
            values.push(KeyValue::new("image publishers", n));
            values.push(KeyValue::new("image publishers lost", self.publisher_losses));
        }
        for (reason, n) in &self.rejected {
            values.push(KeyValue::new(format!("rejected: {reason}"), n));
        }
        for l in &mut self.levels {
            let p = l.points;
            values.push(KeyValue::new(format!("points_{p} published"), l.published));
            if let Some(n) = l.subscribers {
                values.push(KeyValue::new(format!("points_{p} subscribers"), n));
            }
            values.push(KeyValue::new(
                format!("points_{p} latency p50 (ms)"),
                ms(percentile(&l.stamp_delay_ms, 50.0)),
            ));
            values.push(KeyValue::new(
                format!("points_{p} latency max (ms)"),
                ms(percentile(&l.stamp_delay_ms, 100.0)),
            ));
            values.push(KeyValue::new(
                format!("points_{p} inference p50 (ms)"),
                ms(percentile(&l.compute_ms, 50.0)),
            ));
            l.stamp_delay_ms.clear();
            l.compute_ms.clear();
        }
        if let Some(d) = &self.detections {
            let (sy, [img, det]) = (&d.sync, ["image", "detections"]);
            values.push(KeyValue::new("detection frames", d.frames));
            values.push(KeyValue::new("objects reconstructed", d.objects));
            values.push(KeyValue::new("pairs", sy.paired));
            for (k, input) in [img, det].into_iter().enumerate() {
                values.push(KeyValue::new(format!("{input} unpaired"), sy.unpaired[k]));
                values.push(KeyValue::new(format!("{input} late"), sy.late[k]));
                values.push(KeyValue::new(format!("{input} dropped (sync queue)"), sy.dropped[k]));
            }
            for (reason, n) in &d.skipped {
                values.push(KeyValue::new(format!("detections skipped: {reason}"), n));
            }
        }
        if let Some(p) = &self.placement {
            values.push(KeyValue::new("cloud frame", "camera"));
            values.push(KeyValue::new("distance source", p.last_source.unwrap_or("none yet")));
            for (source, n) in &p.placed {
                values.push(KeyValue::new(format!("objects placed by {source}"), n));
            }
            for (reason, n) in &p.not_placed {
                values.push(KeyValue::new(format!("frames not placed: {reason}"), n));
            }
        }
        for (sink, n) in &self.sink_errors {
            values.push(KeyValue::new(format!("{sink} errors"), n));
        }
        if self.inference_errors > 0 {
            values.push(KeyValue::new("inference errors", self.inference_errors));
        }
        match &self.recording {
            Some(Ok(path)) => values.push(KeyValue::new("recording", format!("to {path}"))),
            Some(Err(reason)) => {
                values.push(KeyValue::new("recording", format!("stopped: {reason}")))
            }
            None => {}
        }
        let idle = self.last_input.is_none_or(|t| t.elapsed() > Duration::from_secs(5));
        let (level, message) =
            if self.inference_errors > 0 && self.window_frames_in > 0 && self.processed == 0 {
                (DiagnosticStatus::ERROR, "inference failing".to_owned())
            } else if let Some(Err(reason)) = &self.recording {
                (DiagnosticStatus::WARN, format!("recording stopped: {reason}"))
            } else if self.window_rejected > 0 {
                (
                    DiagnosticStatus::WARN,
                    self.last_problem.clone().unwrap_or_else(|| "rejecting input".into()),
                )
            } else if idle && self.image_publishers == Some(0) && self.publisher_losses > 0 {
                (DiagnosticStatus::WARN, format!("image publisher lost on {}", self.input_topic))
            } else if idle && self.image_publishers == Some(0) {
                (DiagnosticStatus::OK, format!("waiting for a publisher on {}", self.input_topic))
            } else if idle {
                (DiagnosticStatus::OK, "waiting for images".to_owned())
            } else {
                (DiagnosticStatus::OK, format!("{rate:.1} Hz in"))
            };
        self.window_start = Instant::now();
        self.window_frames_in = 0;
        self.window_rejected = 0;
        DiagnosticArray {
            header: Header { stamp: now, frame_id: String::new() },
            status: vec![DiagnosticStatus {
                level,
                name: format!("{node_name}: reconstruction"),
                message,
                hardware_id: "densepcr".into(),
                values,
            }],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn value<'a>(a: &'a DiagnosticArray, key: &str) -> &'a str {
        a.status[0]
            .values
            .iter()
            .find(|kv| kv.key == key)
            .map_or("<missing>", |kv| kv.value.as_str())
    }

    #[test]
    fn graph_changes_are_logged_counted_and_reported() {
        let mut s = Stats::new("m", "/image", &[1024, 4096]);
        assert_eq!(s.set_graph(0, &[(1024, 0)]), None, "nothing yet, nothing to say");
        assert_eq!(value(&s.report("densepcr", Time::default()), "image publishers"), "0");
        assert!(
            s.report("densepcr", Time::default()).status[0]
                .message
                .contains("waiting for a publisher on /image")
        );
        assert!(
            s.set_graph(1, &[(1024, 2)]).expect("change").contains("/image: 1 publisher(s), was 0")
        );
        let lost = s.set_graph(0, &[(1024, 1)]).expect("change");
        assert!(
            lost.contains("every publisher is gone")
                && lost.contains("points_1024: 1 subscriber(s), was 2"),
            "{lost}"
        );
        let r = s.report("densepcr", Time::default());
        assert_eq!(r.status[0].level, DiagnosticStatus::WARN);
        assert_eq!(r.status[0].message, "image publisher lost on /image");
        assert_eq!(
            (value(&r, "image publishers lost"), value(&r, "points_1024 subscribers")),
            ("1", "1")
        );
        assert_eq!(
            value(&r, "points_4096 subscribers"),
            "<missing>",
            "not published, not reported"
        );
        assert!(s.set_graph(1, &[(1024, 1)]).expect("back").contains("1 publisher(s), was 0"));
        assert_eq!(s.report("densepcr", Time::default()).status[0].level, DiagnosticStatus::OK);
    }

    #[test]
    fn detections_mode_reports_pairing_and_skips() {
        let mut s = Stats::new("paper (test)", "/image", &[1024]);
        assert_eq!(value(&s.report("densepcr", Time::default()), "pairs"), "<missing>");
        let mut d = DetectionStats { frames: 3, objects: 5, ..DetectionStats::default() };
        d.skipped.insert("small_box", 2);
        d.sync.paired = 3;
        d.sync.unpaired = [1, 0];
        d.sync.late = [0, 4];
        d.sync.dropped = [0, 2];
        s.detections = Some(d);
        let r = s.report("densepcr", Time::default());
        for (key, want) in [
            ("detection frames", "3"),
            ("objects reconstructed", "5"),
            ("pairs", "3"),
            ("image unpaired", "1"),
            ("detections late", "4"),
            ("detections dropped (sync queue)", "2"),
            ("detections skipped: small_box", "2"),
        ] {
            assert_eq!(value(&r, key), want, "{key}");
        }
    }

    #[test]
    fn camera_frame_reports_distance_sources() {
        let mut s = Stats::new("paper (test)", "/image", &[1024]);
        assert_eq!(value(&s.report("densepcr", Time::default()), "cloud frame"), "<missing>");
        let mut p = PlacementStats::default();
        p.placed.insert("depth", 4);
        p.placed.insert("size_prior", 1);
        p.not_placed.insert("no_camera_info", 2);
        p.last_source = Some("depth");
        s.placement = Some(p);
        let r = s.report("densepcr", Time::default());
        for (key, want) in [
            ("cloud frame", "camera"),
            ("distance source", "depth"),
            ("objects placed by depth", "4"),
            ("objects placed by size_prior", "1"),
            ("frames not placed: no_camera_info", "2"),
        ] {
            assert_eq!(value(&r, key), want, "{key}");
        }
    }

    #[test]
    fn report_counts_and_resets_the_window() {
        let mut s = Stats::new("paper (test)", "/image", &[1024, 4096]);
        let stamp = Time { sec: 100, nanosec: 0 };
        let header = Header { stamp, frame_id: "cam".into() };
        s.frame_in();
        s.processed += 1;
        s.level(0, &header, Duration::from_millis(40), &Time { sec: 100, nanosec: 50_000_000 });
        s.level(1, &header, Duration::from_millis(90), &Time { sec: 100, nanosec: 120_000_000 });
        s.reject("data_too_short", "image data has 3 bytes, height × step needs 12");
        let a = s.report("densepcr", Time { sec: 101, nanosec: 0 });
        let st = &a.status[0];
        assert_eq!(st.name, "densepcr: reconstruction");
        assert_eq!(st.level, DiagnosticStatus::WARN);
        assert!(st.message.contains("data has 3 bytes"), "{}", st.message);
        assert_eq!(value(&a, "frames in"), "2");
        assert_eq!(value(&a, "rejected: data_too_short"), "1");
        assert_eq!(value(&a, "points_1024 latency p50 (ms)"), "50.0");
        assert_eq!(value(&a, "points_4096 latency p50 (ms)"), "120.0");
        assert_eq!(value(&a, "points_4096 inference p50 (ms)"), "90.0");
        // The next window has no samples and no rejects: latency unknown, level OK again.
        let b = s.report("densepcr", Time { sec: 102, nanosec: 0 });
        assert_eq!(b.status[0].level, DiagnosticStatus::OK);
        assert_eq!(value(&b, "points_1024 latency p50 (ms)"), "-");
        assert_eq!(value(&b, "points_1024 published"), "1");
    }
}
