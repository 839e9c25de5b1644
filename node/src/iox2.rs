//! The iceoryx2 sink: every pyramid level as a zero-copy shared-memory sample for consumers on
//! this host, in the cross-language layout of DESIGN.md (payload `[f32]` x y z interleaved, user
//! header [`CloudHeader`], service `<prefix>/points_<count>`).
//!
//! The node must never wait for a consumer: services are created with safe overflow (a full
//! subscriber buffer loses its oldest sample, not the publisher's time) and the publisher
//! discards rather than retries should it meet a service created without it. A SIGKILLed
//! consumer keeps at most its borrowed samples, which iceoryx2 preallocates for, so loans never
//! run dry; its port is removed by the dead-node cleanup that [`Iox2Clouds::active`] runs.

use std::time::Duration;

use densepcr_msgs::shm::CloudHeader;
use iceoryx2::node::{NodeCreationFailure, NodeListFailure, NodeView};
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::update_connections::{ConnectionFailure, UpdateConnections};
use iceoryx2::port::{LoanError, SendError};
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;

use crate::pipeline::{Level, Sink};

/// Service-name prefix when none is configured: `densepcr/points_1024` …
pub const DEFAULT_PREFIX: &str = "densepcr";

/// Thread-safe flavour of the IPC service: the pipeline moves its sinks onto the inference
/// thread. It shares the shared-memory layout with plain `ipc::Service`, so C, C++, Python and
/// single-threaded Rust peers see the same services.
pub type Iox2Service = ipc_threadsafe::Service;

/// The service settings this node creates its services with (an existing service, e.g. one a
/// consumer created with iceoryx2's defaults, is opened as it is).
pub mod qos {
    /// Newest-wins queue per subscriber; a consumer may ask for a shorter one.
    pub const SUBSCRIBER_MAX_BUFFER_SIZE: usize = 4;
    /// Samples a consumer may hold at once; preallocated for every subscriber.
    pub const SUBSCRIBER_MAX_BORROWED_SAMPLES: usize = 2;
    pub const MAX_SUBSCRIBERS: usize = 8;
    /// Room for a restarted node beside a dying one.
    pub const MAX_PUBLISHERS: usize = 2;
    /// Volatile, like the DDS topics: a late subscriber gets the next cloud, not an old one.
    pub const HISTORY_SIZE: usize = 0;
}

/// How long to wait for another process that is removing the same dead node.
const CLEANUP_WAIT: Duration = Duration::from_millis(100);

/// `<prefix>/points_<count>`.
pub fn service_name(prefix: &str, point_count: usize) -> String {
    format!("{prefix}/points_{point_count}")
}

#[derive(Debug, thiserror::Error)]
pub enum Iox2Error {
    #[error("cannot create the iceoryx2 node: {0}")]
    Node(NodeCreationFailure),
    #[error("cannot list iceoryx2 nodes to clean up after dead ones: {0}")]
    ListNodes(NodeListFailure),
    #[error("`{name}` is not a valid iceoryx2 service name: {reason}")]
    ServiceName { name: String, reason: String },
    #[error("cannot open or create iceoryx2 service `{service}`: {source}")]
    Service { service: String, source: PublishSubscribeOpenOrCreateError },
    #[error(
        "iceoryx2 service `{service}` exists with other settings and could not be opened as it is: {source} \
         (another program uses this name with a different payload or header type?)"
    )]
    ServiceAsItIs { service: String, source: PublishSubscribeOpenError },
    #[error("cannot create a publisher on iceoryx2 service `{service}`: {source}")]
    Publisher { service: String, source: PublisherCreateError },
    #[error("no iceoryx2 service for level {index} (this sink has {levels} levels)")]
    UnknownLevel { index: usize, levels: usize },
    #[error(
        "level {index} has {points} points, iceoryx2 service `{service}` holds at most {capacity}"
    )]
    TooManyPoints { service: String, index: usize, points: usize, capacity: usize },
    #[error("cannot loan a sample on iceoryx2 service `{service}`: {source}")]
    Loan { service: String, source: LoanError },
    #[error("cannot send on iceoryx2 service `{service}`: {source}")]
    Send { service: String, source: SendError },
    #[error("cannot update the subscriber connections of iceoryx2 service `{service}`: {source}")]
    Connections { service: String, source: ConnectionFailure },
}

/// What opening found: the fallback matters to an operator wondering why a queue is shorter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Opened {
    /// Created here, or opened with the settings of [`qos`].
    WithOurSettings,
    /// Someone else created the service with other settings; opened as it is.
    AsItIs,
}

struct LevelPort {
    service_name: String,
    capacity: usize,
    service: PubSubFactory<Iox2Service, [f32], CloudHeader>,
    publisher: Publisher<Iox2Service, [f32], CloudHeader>,
}

/// Publishes each pyramid level on its own iceoryx2 service.
pub struct Iox2Clouds {
    // Ports before the node: they must drop first.
    ports: Vec<LevelPort>,
    node: Node<Iox2Service>,
    stale_removed: usize,
    opened: Vec<Opened>,
}

impl std::fmt::Debug for Iox2Clouds {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Iox2Clouds")
            .field("services", &self.service_names())
            .field("stale_removed", &self.stale_removed)
            .finish()
    }
}

/// Removes the stale resources of every node whose process died without cleaning up (SIGKILL,
/// crash); returns how many were removed. Nodes another process is cleaning up are skipped.
pub fn remove_stale_nodes() -> Result<usize, Iox2Error> {
    quiet_iceoryx2_logs();
    let mut removed = 0;
    Node::<Iox2Service>::list(Config::global_config(), |state| {
        if let NodeState::Dead(view) = state {
            let id = *view.id();
            // Waits briefly should another process be removing the same node right now.
            match view.blocking_remove_stale_resources(CLEANUP_WAIT) {
                Ok(()) => removed += 1,
                Err(e) => tracing::debug!("stale iceoryx2 node {id:?} not removed: {e:?}"),
            }
        }
        CallbackProgression::Continue
    })
    .map_err(Iox2Error::ListNodes)?;
    Ok(removed)
}

/// The service factory of a cloud topic: `[f32]` payload, [`CloudHeader`] user header.
pub type CloudServiceFactory = PubSubFactory<Iox2Service, [f32], CloudHeader>;

/// Opens `name` with `[f32]` payload and [`CloudHeader`], creating it with [`qos`] if absent;
/// an existing service with other settings is opened as it is.
pub fn open_cloud_service(
    node: &Node<Iox2Service>,
    name: &str,
    buffer: usize,
) -> Result<(CloudServiceFactory, Opened), Iox2Error> {
    let service_name = ServiceName::new(name)
        .map_err(|e| Iox2Error::ServiceName { name: name.to_owned(), reason: format!("{e:?}") })?;
    let ours = node
        .service_builder(&service_name)
        .publish_subscribe::<[f32]>()
        .user_header::<CloudHeader>()
        .enable_safe_overflow(true)
        .subscriber_max_buffer_size(buffer)
        .subscriber_max_borrowed_samples(qos::SUBSCRIBER_MAX_BORROWED_SAMPLES)
        .max_subscribers(qos::MAX_SUBSCRIBERS)
        .max_publishers(qos::MAX_PUBLISHERS)
        .history_size(qos::HISTORY_SIZE)
        .open_or_create();
    match ours {
        Ok(s) => Ok((s, Opened::WithOurSettings)),
        // Exists, with settings that differ from ours (e.g. created by a consumer with
        // iceoryx2's defaults): the layout is what matters, so take it as it is.
        Err(PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(e))
            if differs_only_in_settings(e) =>
        {
            let s = node
                .service_builder(&service_name)
                .publish_subscribe::<[f32]>()
                .user_header::<CloudHeader>()
                .open()
                .map_err(|source| Iox2Error::ServiceAsItIs { service: name.to_owned(), source })?;
            let sc = s.static_config();
            tracing::info!(
                "iceoryx2 service `{name}` existed with other settings ({e}); opened as it is: buffer {}, \
                 subscribers {}, safe overflow {}",
                sc.subscriber_max_buffer_size(),
                sc.max_subscribers(),
                sc.has_safe_overflow()
            );
            Ok((s, Opened::AsItIs))
        }
        Err(source) => Err(Iox2Error::Service { service: name.to_owned(), source }),
    }
}

fn differs_only_in_settings(e: PublishSubscribeOpenError) -> bool {
    use PublishSubscribeOpenError as E;
    matches!(
        e,
        E::DoesNotSupportRequestedMinBufferSize
            | E::DoesNotSupportRequestedMinHistorySize
            | E::DoesNotSupportRequestedMinSubscriberBorrowedSamples
            | E::DoesNotSupportRequestedAmountOfPublishers
            | E::DoesNotSupportRequestedAmountOfSubscribers
            | E::IncompatibleOverflowBehavior
    )
}

/// iceoryx2 logs to stderr on its own (e.g. a warning that no config file exists, which is
/// normal); keep it to errors unless the user sets `IOX2_LOG_LEVEL`.
fn quiet_iceoryx2_logs() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error)
    });
}

/// An iceoryx2 node of this name, leaving SIGINT/SIGTERM to the application's own handler.
pub fn create_node(name: &str) -> Result<Node<Iox2Service>, Iox2Error> {
    quiet_iceoryx2_logs();
    let mut builder = NodeBuilder::new().signal_handling_mode(SignalHandlingMode::Disabled);
    // A bad node name only loses a label in `iox2 node list`; not worth failing for.
    if let Ok(n) = NodeName::new(name) {
        builder = builder.name(&n);
    }
    builder.create::<Iox2Service>().map_err(Iox2Error::Node)
}

impl Iox2Clouds {
    /// One service per level, `<prefix>/points_<count>` for each count of `level_sizes` (coarse
    /// to fine), after removing what dead nodes left behind.
    pub fn new(prefix: &str, level_sizes: &[usize]) -> Result<Self, Iox2Error> {
        Self::with_objects(prefix, level_sizes, 1)
    }

    /// As [`Iox2Clouds::new`], for frames of up to `objects` samples each (the detections
    /// mode): each subscriber's queue holds two such frames.
    pub fn with_objects(
        prefix: &str,
        level_sizes: &[usize],
        objects: usize,
    ) -> Result<Self, Iox2Error> {
        let buffer = qos::SUBSCRIBER_MAX_BUFFER_SIZE.max(2 * objects);
        let stale_removed = remove_stale_nodes()?;
        if stale_removed > 0 {
            tracing::info!("removed the iceoryx2 resources of {stale_removed} dead node(s)");
        }
        let node = create_node("densepcr")?;
        let mut ports = Vec::with_capacity(level_sizes.len());
        let mut opened = Vec::with_capacity(level_sizes.len());
        for &count in level_sizes {
            let name = service_name(prefix, count);
            let (service, how) = open_cloud_service(&node, &name, buffer)?;
            let capacity = 3 * count;
            let publisher = service
                .publisher_builder()
                .initial_max_slice_len(capacity)
                // A growing pool can lose the last sample on shutdown (iceoryx2 FAQ "Losing
                // Dynamic Data"); the size per level is fixed anyway.
                .allocation_strategy(AllocationStrategy::Static)
                .backpressure_strategy(BackpressureStrategy::DiscardData)
                .create()
                .map_err(|source| Iox2Error::Publisher { service: name.clone(), source })?;
            opened.push(how);
            ports.push(LevelPort { service_name: name, capacity: count, service, publisher });
        }
        Ok(Self { ports, node, stale_removed, opened })
    }

    /// The default prefix and the paper's level sizes.
    pub fn with_defaults() -> Result<Self, Iox2Error> {
        Self::new(DEFAULT_PREFIX, &[1024, 4096, 16384])
    }

    pub fn service_names(&self) -> Vec<&str> {
        self.ports.iter().map(|p| p.service_name.as_str()).collect()
    }

    /// How many dead nodes' resources the constructor removed.
    pub fn stale_removed(&self) -> usize {
        self.stale_removed
    }

    /// Per level, whether the service carries our settings or someone else's.
    pub fn opened(&self) -> &[Opened] {
        &self.opened
    }

    /// Subscribers connected now, per level. Connects new subscribers first and drops the ports
    /// of consumers whose process died, so a SIGKILLed consumer does not keep the node busy.
    pub fn subscriber_counts(&self) -> Result<Vec<usize>, Iox2Error> {
        let mut counts = Vec::with_capacity(self.ports.len());
        let mut cleaned = false;
        for p in &self.ports {
            p.publisher.update_connections().map_err(|source| Iox2Error::Connections {
                service: p.service_name.clone(),
                source,
            })?;
            let mut n = p.service.dynamic_config().number_of_subscribers();
            if n > 0 && !cleaned {
                // Only worth the directory scan when someone appears to listen.
                let state = self.node.blocking_cleanup_dead_nodes(CLEANUP_WAIT);
                if state.cleanups > 0 {
                    tracing::info!("removed {} dead iceoryx2 node(s)", state.cleanups);
                }
                cleaned = true;
                n = p.service.dynamic_config().number_of_subscribers();
            }
            counts.push(n);
        }
        Ok(counts)
    }

    /// Loans a sample for `level`, writes header and points into shared memory and sends it;
    /// in the detections mode one sample per object (an empty frame sends one of 0 points).
    /// Returns the number of subscribers the last sample reached.
    pub fn publish(&self, level: &Level<'_>) -> Result<usize, Iox2Error> {
        let port = self
            .ports
            .get(level.index)
            .ok_or(Iox2Error::UnknownLevel { index: level.index, levels: self.ports.len() })?;
        let Some(objects) = level.objects else {
            return self.send(port, level, level.points, 0, 0);
        };
        if objects.ids.is_empty() {
            return self.send(port, level, &[], 0, 0);
        }
        // At most 64 objects (`max_detections`), and an index is the detection's in its array.
        let count = u16::try_from(objects.ids.len()).unwrap_or(u16::MAX);
        let mut reached = 0;
        for (id, points) in objects.ids.iter().zip(level.points.chunks(level.size.max(1))) {
            let index = u16::try_from(*id).unwrap_or(u16::MAX);
            reached = self.send(port, level, points, index, count)?;
        }
        Ok(reached)
    }

    fn send(
        &self,
        port: &LevelPort,
        level: &Level<'_>,
        points: &[[f32; 3]],
        object_index: u16,
        object_count: u16,
    ) -> Result<usize, Iox2Error> {
        let n = points.len();
        if n > port.capacity {
            return Err(Iox2Error::TooManyPoints {
                service: port.service_name.clone(),
                index: level.index,
                points: n,
                capacity: port.capacity,
            });
        }
        let mut sample = port
            .publisher
            .loan_slice_uninit(3 * n)
            .map_err(|source| Iox2Error::Loan { service: port.service_name.clone(), source })?;
        // Bounded by the capacity check above (a level holds at most 16384 points).
        let point_count = u32::try_from(n).unwrap_or(u32::MAX);
        let mut header = CloudHeader::new(
            level.header.stamp,
            level.sequence,
            level.index as u32,
            point_count,
            &level.header.frame_id,
        );
        (header.object_index, header.object_count) = (object_index, object_count);
        *sample.user_header_mut() = header;
        let sample = sample.write_from_slice(points.as_flattened());
        sample
            .send()
            .map_err(|source| Iox2Error::Send { service: port.service_name.clone(), source })
    }
}

impl Sink for Iox2Clouds {
    fn name(&self) -> &str {
        "iceoryx2"
    }

    fn active(&self) -> bool {
        match self.subscriber_counts() {
            Ok(counts) => counts.iter().any(|&n| n > 0),
            Err(e) => {
                tracing::warn!("iceoryx2: {e}");
                // Publishing anyway is the safe side: a consumer may be there.
                true
            }
        }
    }

    fn level(&mut self, level: &Level<'_>) -> anyhow::Result<()> {
        self.publish(level)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use densepcr_msgs::builtin_interfaces::Time;
    use densepcr_msgs::std_msgs::Header;

    use super::*;

    fn unique_prefix(tag: &str) -> String {
        format!("densepcr_unit_{}_{tag}", std::process::id())
    }

    #[test]
    fn services_are_named_by_point_count() {
        assert_eq!(service_name("densepcr", 1024), "densepcr/points_1024");
        let clouds = Iox2Clouds::new(&unique_prefix("names"), &[8, 32]).expect("clouds");
        let p = unique_prefix("names");
        assert_eq!(clouds.service_names(), vec![format!("{p}/points_8"), format!("{p}/points_32")]);
        assert_eq!(clouds.opened(), &[Opened::WithOurSettings, Opened::WithOurSettings]);
    }

    #[test]
    fn a_level_reaches_a_subscriber_in_place_with_its_header() {
        let prefix = unique_prefix("roundtrip");
        let mut clouds = Iox2Clouds::new(&prefix, &[4, 16]).expect("clouds");
        assert!(!clouds.active(), "nobody subscribed yet");

        let node = NodeBuilder::new().create::<ipc::Service>().expect("node");
        let service = node
            .service_builder(&ServiceName::new(&service_name(&prefix, 16)).expect("name"))
            .publish_subscribe::<[f32]>()
            .user_header::<CloudHeader>()
            .open()
            .expect("open");
        let subscriber = service.subscriber_builder().create().expect("subscriber");
        assert!(clouds.active());

        let points: Vec<[f32; 3]> =
            (0..16).map(|i| [i as f32, -(i as f32), 0.5 + i as f32]).collect();
        let long_id = "é".repeat(100); // 200 bytes; 128 is not a char boundary
        let header = Header { stamp: Time { sec: 12, nanosec: 34 }, frame_id: long_id };
        let level = Level::single(1, &points, &header, 9);
        clouds.level(&level).expect("publish");

        let sample = subscriber.receive().expect("receive").expect("a sample");
        let h = sample.user_header();
        assert_eq!(
            (h.stamp_sec, h.stamp_nanosec, h.sequence, h.level, h.point_count),
            (12, 34, 9, 1, 16)
        );
        assert_eq!(h.frame_id(), Some("é".repeat(64).as_str()));
        assert_eq!(sample.payload(), points.as_flattened());
    }

    #[test]
    fn a_detections_frame_sends_one_sample_per_object() {
        let prefix = unique_prefix("objects");
        let mut clouds = Iox2Clouds::with_objects(&prefix, &[4], 3).expect("clouds");
        let node = NodeBuilder::new().create::<ipc::Service>().expect("node");
        let service = node
            .service_builder(&ServiceName::new(&service_name(&prefix, 4)).expect("name"))
            .publish_subscribe::<[f32]>()
            .user_header::<CloudHeader>()
            .open()
            .expect("open");
        // Two frames of three objects fit every subscriber's queue.
        assert_eq!(service.static_config().subscriber_max_buffer_size(), 6);
        let subscriber = service.subscriber_builder().create().expect("subscriber");
        let points: Vec<[f32; 3]> = (0..8).map(|i| [i as f32, 0.0, 1.0]).collect();
        let header = Header { frame_id: "cam".into(), ..Header::default() };
        let objects = crate::pipeline::Objects { ids: vec![2, 5], detections: vec![] };
        let level =
            Level { size: 4, objects: Some(&objects), ..Level::single(0, &points, &header, 3) };
        clouds.level(&level).expect("publish");
        for (k, id) in [2u16, 5].into_iter().enumerate() {
            let sample = subscriber.receive().expect("receive").expect("a sample per object");
            let h = sample.user_header();
            assert_eq!((h.sequence, h.point_count, h.object_index, h.object_count), (3, 4, id, 2));
            assert_eq!(sample.payload(), points[4 * k..4 * k + 4].as_flattened());
        }
        // No objects: one empty sample, so a consumer sees that the frame was processed.
        let none = crate::pipeline::Objects::default();
        clouds
            .level(&Level { size: 4, objects: Some(&none), ..Level::single(0, &[], &header, 4) })
            .expect("publish");
        let sample = subscriber.receive().expect("receive").expect("an empty sample");
        let h = sample.user_header();
        assert_eq!((h.sequence, h.point_count, h.object_count), (4, 0, 0));
        assert!(subscriber.receive().expect("receive").is_none());
    }

    #[test]
    fn bad_levels_are_typed_errors() {
        let clouds = Iox2Clouds::new(&unique_prefix("bad"), &[4]).expect("clouds");
        let header = Header::default();
        let five = [[0.0f32; 3]; 5];
        let l = Level::single(0, &five, &header, 0);
        assert!(matches!(
            clouds.publish(&l),
            Err(Iox2Error::TooManyPoints { points: 5, capacity: 4, .. })
        ));
        let l = Level::single(3, &five[..1], &header, 0);
        assert!(matches!(clouds.publish(&l), Err(Iox2Error::UnknownLevel { index: 3, levels: 1 })));
    }

    #[test]
    fn a_service_created_with_default_settings_is_opened_as_it_is() {
        let prefix = unique_prefix("defaults");
        let node = NodeBuilder::new().create::<ipc::Service>().expect("node");
        // What a consumer that starts first (Python, default builder) creates.
        let _existing = node
            .service_builder(&ServiceName::new(&service_name(&prefix, 4)).expect("name"))
            .publish_subscribe::<[f32]>()
            .user_header::<CloudHeader>()
            .subscriber_max_buffer_size(1)
            .max_subscribers(1)
            .create()
            .expect("create");
        let clouds = Iox2Clouds::new(&prefix, &[4]).expect("clouds");
        assert_eq!(clouds.opened(), &[Opened::AsItIs]);
    }

    #[test]
    fn a_service_of_another_type_is_an_error_naming_it() {
        let prefix = unique_prefix("othertype");
        let node = NodeBuilder::new().create::<ipc::Service>().expect("node");
        let _existing = node
            .service_builder(&ServiceName::new(&service_name(&prefix, 4)).expect("name"))
            .publish_subscribe::<[u8]>()
            .create()
            .expect("create");
        let err = Iox2Clouds::new(&prefix, &[4]).expect_err("type clash");
        assert!(err.to_string().contains(&service_name(&prefix, 4)), "{err}");
    }
}
