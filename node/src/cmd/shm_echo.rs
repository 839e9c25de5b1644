//! `densepcr shm-echo`: subscribes the node's iceoryx2 clouds and prints, once a second per
//! level, what `ros2 topic hz` would: rate, latency (now − header stamp), point count and
//! sequence gaps — so a user can see that the shared-memory path works.

use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context as _;
use densepcr_msgs::builtin_interfaces::Time;
use densepcr_msgs::shm::CloudHeader;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
use iceoryx2::service::static_config::messaging_pattern::MessagingPattern as StaticPattern;

use densepcr_node::iox2::{DEFAULT_PREFIX, Iox2Service, create_node, service_name};

#[derive(Debug, Clone, clap::Args)]
pub struct ShmEchoArgs {
    /// Level to show: an index (0 = coarsest) or a point count (1024, 4096, 16384); repeat for
    /// several. Default: every level the node publishes.
    #[arg(long = "level", value_name = "N")]
    pub levels: Vec<usize>,
    /// iceoryx2 service-name prefix: the services are `<PREFIX>/points_<count>`.
    #[arg(long, default_value = DEFAULT_PREFIX)]
    pub prefix: String,
    /// Exit after K clouds on every shown level.
    #[arg(long, value_name = "K")]
    pub count: Option<u64>,
    /// Exit after SECS seconds (exit status 1 if no cloud arrived by then).
    #[arg(long, value_name = "SECS")]
    pub timeout: Option<f64>,
}

/// Without an event service to wait on, the subscriber polls; this bounds what polling adds to
/// the latency it reports.
const POLL: Duration = Duration::from_micros(250);
const REPORT: Duration = Duration::from_secs(1);

/// Point counts of the `<prefix>/points_<count>` publish-subscribe services that exist now.
fn discover(prefix: &str) -> anyhow::Result<Vec<usize>> {
    let head = format!("{prefix}/points_");
    let mut counts = Vec::new();
    Iox2Service::list(Config::global_config(), |details| {
        let cfg = &details.static_details;
        if matches!(cfg.messaging_pattern(), StaticPattern::PublishSubscribe(_))
            && let Some(n) =
                cfg.name().as_str().strip_prefix(&head).and_then(|n| n.parse::<usize>().ok())
        {
            counts.push(n);
        }
        CallbackProgression::Continue
    })
    .map_err(|e| anyhow::anyhow!("{e:?}"))
    .context("listing iceoryx2 services")?;
    counts.sort_unstable();
    counts.dedup();
    Ok(counts)
}

/// Which of the `available` counts (sorted) the user asked for; `None` while one is missing.
fn resolve(wanted: &[usize], available: &[usize]) -> Option<Vec<usize>> {
    if wanted.is_empty() {
        return (!available.is_empty()).then(|| available.to_vec());
    }
    wanted
        .iter()
        .map(|&w| if available.contains(&w) { Some(w) } else { available.get(w).copied() })
        .collect()
}

/// What one level saw since the last report, and overall.
struct LevelStats {
    name: String,
    subscriber: Subscriber<Iox2Service, [f32], CloudHeader>,
    total: u64,
    window: u64,
    latencies_ms: Vec<f64>,
    gaps: u64,
    last_sequence: Option<u64>,
    last_points: u32,
    frame_id: String,
}

impl LevelStats {
    fn take(&mut self, h: &CloudHeader, now: Time) {
        self.total += 1;
        self.window += 1;
        if h.stamp_sec != 0 || h.stamp_nanosec != 0 {
            self.latencies_ms.push((now.as_nanos() - h.stamp().as_nanos()) as f64 / 1e6);
        }
        if let Some(last) = self.last_sequence
            && h.sequence > last + 1
        {
            self.gaps += h.sequence - last - 1;
        }
        self.last_sequence = Some(h.sequence);
        self.last_points = h.point_count;
        self.frame_id = h.frame_id().unwrap_or("<invalid UTF-8>").to_owned();
    }

    fn report(&mut self, elapsed: Duration) -> String {
        let line = if self.window == 0 {
            format!("{}: no clouds", self.name)
        } else {
            let rate = self.window as f64 / elapsed.as_secs_f64();
            let latency = if self.latencies_ms.is_empty() {
                "latency - (unstamped)".to_owned()
            } else {
                self.latencies_ms.sort_by(f64::total_cmp);
                let p50 = self.latencies_ms[self.latencies_ms.len() / 2];
                let max = self.latencies_ms[self.latencies_ms.len() - 1];
                format!("latency p50 {p50:.3} ms max {max:.3} ms")
            };
            format!(
                "{}: {rate:.2} Hz  {latency}  {} points  seq {}  gaps {}  frame `{}`",
                self.name,
                self.last_points,
                self.last_sequence.unwrap_or(0),
                self.gaps,
                self.frame_id
            )
        };
        self.window = 0;
        self.latencies_ms.clear();
        line
    }
}

fn subscribe(node: &Node<Iox2Service>, name: &str) -> anyhow::Result<Option<LevelStats>> {
    let service_name = ServiceName::new(name)
        .map_err(|e| anyhow::anyhow!("invalid service name `{name}`: {e:?}"))?;
    let service = match node
        .service_builder(&service_name)
        .publish_subscribe::<[f32]>()
        .user_header::<CloudHeader>()
        .open()
    {
        Ok(s) => s,
        // Gone between listing and opening (the node stopped): look again later.
        Err(PublishSubscribeOpenError::DoesNotExist) => return Ok(None),
        Err(PublishSubscribeOpenError::IncompatibleTypes) => anyhow::bail!(
            "iceoryx2 service `{name}` does not carry densepcr clouds (payload [f32] with user header \
             densepcr::CloudHeader); is another program using this name?"
        ),
        Err(e) => {
            return Err(anyhow::anyhow!("{e}"))
                .with_context(|| format!("opening iceoryx2 service `{name}`"));
        }
    };
    let subscriber = service
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("{e:?}"))
        .with_context(|| format!("subscribing iceoryx2 service `{name}`"))?;
    Ok(Some(LevelStats {
        name: name.to_owned(),
        subscriber,
        total: 0,
        window: 0,
        latencies_ms: Vec::new(),
        gaps: 0,
        last_sequence: None,
        last_points: 0,
        frame_id: String::new(),
    }))
}

pub fn run(args: ShmEchoArgs) -> anyhow::Result<ExitCode> {
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        // Fails only when the application installed its own handler; that one then decides.
        if let Err(e) = ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst)) {
            tracing::debug!("no Ctrl-C handler of our own: {e}");
        }
    }
    let start = Instant::now();
    let deadline = args.timeout.map(|s| start + Duration::from_secs_f64(s.max(0.0)));
    let node = create_node("densepcr-shm-echo").context("starting iceoryx2")?;

    let mut levels: Vec<LevelStats> = Vec::new();
    let mut waiting_said = false;
    let mut last_scan: Option<Instant> = None;
    let mut last_report = Instant::now();
    loop {
        if stop.load(Ordering::SeqCst) {
            break;
        }
        if deadline.is_some_and(|d| Instant::now() >= d) {
            if levels.iter().all(|l| l.total == 0) {
                eprintln!(
                    "shm-echo: no cloud within {:.1} s on iceoryx2 services `{}/points_*`",
                    args.timeout.unwrap_or_default(),
                    args.prefix
                );
                return Ok(ExitCode::FAILURE);
            }
            break;
        }
        // Look for (new) services: quickly while there is none, then once a report interval.
        let scan_every = if levels.is_empty() { Duration::from_millis(100) } else { REPORT };
        if last_scan.is_none_or(|t| t.elapsed() >= scan_every) {
            last_scan = Some(Instant::now());
            let available = discover(&args.prefix)?;
            match resolve(&args.levels, &available) {
                Some(counts) => {
                    for c in counts {
                        let name = service_name(&args.prefix, c);
                        if !levels.iter().any(|l| l.name == name)
                            && let Some(l) = subscribe(&node, &name)?
                        {
                            println!("subscribed to {name}");
                            levels.push(l);
                        }
                    }
                }
                None if !waiting_said && levels.is_empty() => {
                    println!(
                        "waiting for iceoryx2 services `{}/points_*`{} (is `densepcr node` running with iceoryx2 on?)",
                        args.prefix,
                        if args.levels.is_empty() {
                            String::new()
                        } else {
                            format!(" (levels {:?})", args.levels)
                        }
                    );
                    waiting_said = true;
                }
                None => {}
            }
        }

        for l in &mut levels {
            while let Some(sample) = l
                .subscriber
                .receive()
                .map_err(|e| anyhow::anyhow!("{e}"))
                .with_context(|| format!("receiving on `{}`", l.name))?
            {
                let h = *sample.user_header();
                drop(sample);
                l.take(&h, Time::now());
            }
        }
        if !levels.is_empty() && last_report.elapsed() >= REPORT {
            let elapsed = last_report.elapsed();
            last_report = Instant::now();
            for l in &mut levels {
                println!("{}", l.report(elapsed));
            }
        }
        if let Some(k) = args.count
            && !levels.is_empty()
            && levels.iter().all(|l| l.total >= k)
        {
            break;
        }
        std::thread::sleep(POLL);
    }
    for l in &levels {
        println!("{}: {} clouds, {} sequence gaps", l.name, l.total, l.gaps);
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn levels_resolve_by_count_or_index() {
        let have = [1024, 4096, 16384];
        assert_eq!(resolve(&[], &have), Some(have.to_vec()));
        assert_eq!(resolve(&[], &[]), None);
        assert_eq!(resolve(&[0, 16384], &have), Some(vec![1024, 16384]));
        assert_eq!(resolve(&[2], &have), Some(vec![16384]));
        // Not there (yet): keep waiting.
        assert_eq!(resolve(&[8192], &have), None);
        assert_eq!(resolve(&[1], &[1024]), None);
    }
}
