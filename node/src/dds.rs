//! DDS adapters (ros2-client 0.12 over RustDDS): the node's context and spinner, the three
//! `~/points_N` cloud publishers as a pipeline [`Sink`], and the `image` subscription.
//!
//! ros2-client reads no `ROS_*` variable except `ROS_DISTRO`, so [`DdsOptions::from_env`] reads
//! `ROS_DOMAIN_ID`, `ROS_AUTOMATIC_DISCOVERY_RANGE` and `ROS_LOCALHOST_ONLY` itself. Loopback-only
//! mode builds the RustDDS participant with `with_only_networks([127.0.0.1])` (multicast joins,
//! multicast sends and advertised unicast locators restricted to loopback) plus
//! `same_host_loopback(true)` (SPDP to the localhost peers' well-known ports), so two
//! participants on this host find each other without any other interface.

use std::future::Future;
use std::net::Ipv4Addr;
use std::pin::pin;
use std::sync::{Arc, Mutex, MutexGuard};
use std::task::{Poll, Wake, Waker};
use std::thread::{self, JoinHandle};

use anyhow::{Context as _, anyhow, bail};
use densepcr_msgs::cloud::{to_point_cloud2, to_point_cloud2_with_ids};
use densepcr_msgs::message::RosMessage;
use densepcr_msgs::sensor_msgs::{Image, PointCloud2};
use densepcr_msgs::vision_msgs::Detection3DArray;
use ros2_client::dds::rustdds::{DomainParticipantBuilder, Topic, TopicDescription};
use ros2_client::qos::{Durability, History, Reliability, WhenFull};
use ros2_client::{
    Context, MessageInfo, MessageTypeName, Name, Node, NodeName, NodeOptions, Publisher,
    QosProfile, Subscription,
};

use crate::pipeline::{Level, Sink};

/// The largest domain id DDS port arithmetic allows (ROS 2 docs: 0–101 and 215–232 are safe).
pub const MAX_DOMAIN_ID: u16 = 232;

/// How the node joins DDS.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DdsOptions {
    pub domain_id: u16,
    /// Restrict discovery and traffic to loopback.
    pub localhost_only: bool,
    /// Node namespace, starting with `/`.
    pub namespace: String,
    pub node_name: String,
    pub enable_rosout: bool,
}

impl Default for DdsOptions {
    fn default() -> Self {
        Self {
            domain_id: 0,
            localhost_only: false,
            namespace: "/".into(),
            node_name: "densepcr".into(),
            enable_rosout: true,
        }
    }
}

impl DdsOptions {
    /// Defaults, with `ROS_DOMAIN_ID` and the localhost-only conventions
    /// (`ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`, `ROS_LOCALHOST_ONLY=1`) from the environment.
    pub fn from_env() -> anyhow::Result<Self> {
        Self::from_vars(|k| std::env::var(k).ok())
    }

    /// [`Self::from_env`] over any variable lookup (for tests).
    pub fn from_vars(var: impl Fn(&str) -> Option<String>) -> anyhow::Result<Self> {
        let domain_id =
            match var("ROS_DOMAIN_ID").map(|s| s.trim().to_owned()).filter(|s| !s.is_empty()) {
                None => 0,
                Some(s) => parse_domain_id(&s)?,
            };
        let range_local = var("ROS_AUTOMATIC_DISCOVERY_RANGE")
            .is_some_and(|v| v.trim().eq_ignore_ascii_case("LOCALHOST"));
        let legacy_local = var("ROS_LOCALHOST_ONLY").is_some_and(|v| v.trim() == "1");
        Ok(Self { domain_id, localhost_only: range_local || legacy_local, ..Self::default() })
    }

    pub fn localhost_only(mut self, on: bool) -> Self {
        self.localhost_only = on;
        self
    }

    pub fn domain_id(mut self, id: u16) -> Self {
        self.domain_id = id;
        self
    }

    pub fn namespace(mut self, ns: &str) -> Self {
        ns.clone_into(&mut self.namespace);
        self
    }

    pub fn node_name(mut self, name: &str) -> Self {
        name.clone_into(&mut self.node_name);
        self
    }
}

fn parse_domain_id(s: &str) -> anyhow::Result<u16> {
    let id: u16 = s.parse().with_context(|| format!("ROS_DOMAIN_ID={s:?} is not a number"))?;
    if id > MAX_DOMAIN_ID {
        bail!("ROS_DOMAIN_ID={id} is above {MAX_DOMAIN_ID}");
    }
    Ok(id)
}

/// Wakes a parked thread: the whole executor the spinner needs.
struct Unpark(thread::Thread);

impl Wake for Unpark {
    fn wake(self: Arc<Self>) {
        self.0.unpark();
    }
    fn wake_by_ref(self: &Arc<Self>) {
        self.0.unpark();
    }
}

/// Runs a future to completion on this thread (no executor crate needed: the spinner's
/// streams are woken by RustDDS's own event-loop thread).
pub fn block_on<F: Future>(fut: F) -> F::Output {
    let mut fut = pin!(fut);
    let waker = Waker::from(Arc::new(Unpark(thread::current())));
    let mut cx = std::task::Context::from_waker(&waker);
    loop {
        if let Poll::Ready(v) = fut.as_mut().poll(&mut cx) {
            return v;
        }
        thread::park();
    }
}

/// A ros2-client context with the node on it and its spinner running on a background thread.
/// Dropping it stops the spinner and leaves the domain (RustDDS tells its peers).
pub struct DdsContext {
    options: DdsOptions,
    context: Context,
    node: Arc<Mutex<Node>>,
    spinner: Option<JoinHandle<()>>,
}

impl DdsContext {
    pub fn new(options: DdsOptions) -> anyhow::Result<Self> {
        Self::with_node_options(options, |o| o)
    }

    /// [`DdsContext::new`], with `configure` adding to the node's options (parameters and
    /// their validator, before the parameter services start).
    pub fn with_node_options(
        options: DdsOptions,
        configure: impl FnOnce(NodeOptions) -> NodeOptions,
    ) -> anyhow::Result<Self> {
        if options.domain_id > MAX_DOMAIN_ID {
            bail!("domain id {} is above {MAX_DOMAIN_ID}", options.domain_id);
        }
        let mut builder = DomainParticipantBuilder::new(options.domain_id).same_host_loopback(true);
        if options.localhost_only {
            builder = builder.with_only_networks([Ipv4Addr::LOCALHOST]);
        }
        let participant = builder.build().map_err(|e| anyhow!("DDS participant: {e}"))?;
        let context = Context::from_domain_participant(participant)
            .map_err(|e| anyhow!("ros2 context: {e}"))?;
        let name = NodeName::new(&options.namespace, &options.node_name)
            .map_err(|e| anyhow!("node name {}/{}: {e:?}", options.namespace, options.node_name))?;
        let mut node = context
            .new_node(name, configure(NodeOptions::new().enable_rosout(options.enable_rosout)))
            .map_err(|e| anyhow!("ros2 node: {e:?}"))?;
        let spinner = node.spinner().map_err(|e| anyhow!("spinner: {e}"))?;
        let handle = thread::Builder::new()
            .name("dds-spinner".into())
            .spawn(move || {
                if let Err(e) = block_on(spinner.spin()) {
                    tracing::warn!("DDS spinner stopped: {e}");
                }
            })
            .context("spawning the DDS spinner thread")?;
        Ok(Self { options, context, node: Arc::new(Mutex::new(node)), spinner: Some(handle) })
    }

    /// [`DdsOptions::from_env`], loopback forced on when `localhost_only` is true.
    pub fn from_env(localhost_only: bool) -> anyhow::Result<Self> {
        let mut o = DdsOptions::from_env()?;
        o.localhost_only |= localhost_only;
        Self::new(o)
    }

    pub fn options(&self) -> &DdsOptions {
        &self.options
    }

    pub fn domain_id(&self) -> u16 {
        self.context.domain_id()
    }

    pub fn context(&self) -> &Context {
        &self.context
    }

    /// The node, locked (ros2-client needs `&mut Node` to create publishers and subscriptions).
    pub fn node(&self) -> MutexGuard<'_, Node> {
        self.node.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// `/ns/densepcr`: the namespace that node-private names (`~/x`) resolve into.
    pub fn private_namespace(&self) -> String {
        let ns = self.options.namespace.trim_end_matches('/');
        format!("{ns}/{}", self.options.node_name)
    }

    /// Resolves a ROS topic name to an absolute one: `~/x` (node-private), `/abs/x`, or
    /// relative `x` (in the node namespace).
    pub fn resolve(&self, topic: &str) -> anyhow::Result<Name> {
        resolve_name(&self.options.namespace, &self.options.node_name, topic)
    }

    /// A publisher of `M` on `name` with `qos`.
    pub fn publisher<M: RosMessage + serde::Serialize>(
        &self,
        name: &str,
        qos: &QosProfile,
    ) -> anyhow::Result<Publisher<M>> {
        let topic = self.topic::<M>(name, qos)?;
        self.node()
            .create_publisher::<M>(&topic, Some(qos.clone()))
            .map_err(|e| anyhow!("publisher {name}: {e}"))
    }

    /// A handle that writes to `/rosout` from any thread.
    pub fn logging_handle(&self) -> ros2_client::NodeLoggingHandle {
        self.node().logging_handle()
    }

    /// Creates a topic of message type `M`.
    pub fn topic<M: RosMessage>(&self, name: &str, qos: &QosProfile) -> anyhow::Result<Topic> {
        let resolved = self.resolve(name)?;
        self.node()
            .create_topic(&resolved, message_type::<M>(), qos)
            .map_err(|e| anyhow!("topic {name}: {e}"))
    }
}

impl Drop for DdsContext {
    fn drop(&mut self) {
        self.node().stop_spinner();
        if let Some(h) = self.spinner.take() {
            let _ = h.join();
        }
    }
}

/// [`DdsContext::resolve`] for a node `namespace`/`node_name`.
pub fn resolve_name(namespace: &str, node_name: &str, topic: &str) -> anyhow::Result<Name> {
    let ns = namespace.trim_end_matches('/');
    // Always resolved to an absolute name here: ros2-client 0.12 turns a relative name in
    // the root namespace into `rt//x` (`Name::to_dds_name` pushes the namespace "/" and
    // then another '/'), which no other ROS 2 node subscribes to.
    let full = if let Some(rest) = topic.strip_prefix("~/") {
        format!("{ns}/{node_name}/{rest}")
    } else if topic.starts_with('/') {
        topic.to_owned()
    } else {
        format!("{ns}/{topic}")
    };
    let (ns, base) = split_name(&full);
    Name::new(&ns, &base).map_err(|e| anyhow!("topic name {topic:?}: {e:?}"))
}

/// `a/b/c` → (`a/b`, `c`); `/c` → (`/`, `c`); `c` → (``, `c`).
fn split_name(full: &str) -> (String, String) {
    match full.rsplit_once('/') {
        Some(("", base)) => ("/".into(), base.into()),
        Some((ns, base)) => (ns.into(), base.into()),
        None => (String::new(), full.into()),
    }
}

/// The ros2-client type name of a message (DDS type `pkg::msg::dds_::Name_`).
pub fn message_type<M: RosMessage>() -> MessageTypeName {
    MessageTypeName::new(M::PACKAGE, M::NAME)
}

/// The DDS type name a topic was created with.
pub fn dds_type_name(topic: &Topic) -> String {
    topic.get_type().name().to_owned()
}

/// Reliable, volatile, keep-last `depth`: the cloud publishers' QoS.
pub fn cloud_qos(depth: usize) -> QosProfile {
    QosProfile::publisher_default()
        .reliability(Reliability::Reliable { when_full: WhenFull::DEFAULT })
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: depth.clamp(1, 5) })
}

/// `rmw_qos_profile_sensor_data`: best effort, volatile, keep-last 5.
pub fn sensor_data_qos() -> QosProfile {
    QosProfile::subscription_default()
        .reliability(Reliability::BestEffort)
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: 5 })
}

/// One `PointCloud2` publisher per pyramid level: `~/points_<count>`, and in the detections
/// mode the `Detection3DArray` publisher (`~/detections_3d`).
pub struct CloudPublishers {
    node: Arc<Mutex<Node>>,
    /// (point count, topic name, publisher), coarse to fine.
    levels: Vec<(usize, String, Publisher<PointCloud2>)>,
    boxes: Option<(String, Publisher<Detection3DArray>)>,
}

impl CloudPublishers {
    /// The paper's three levels.
    pub const LEVELS: [usize; 3] = [1024, 4096, 16384];

    /// Publishers for `sizes` (coarse to fine) on `~/points_<n>`, QoS [`cloud_qos`]`(depth)`.
    pub fn new(ctx: &DdsContext, sizes: &[usize], depth: usize) -> anyhow::Result<Self> {
        let names: Vec<(usize, String)> =
            sizes.iter().map(|&n| (n, format!("{}/points_{n}", ctx.private_namespace()))).collect();
        Self::with_names(ctx, &names, depth)
    }

    /// Publishers of clouds of `n` points on the given (remapped) topic names.
    pub fn with_names(
        ctx: &DdsContext,
        names: &[(usize, String)],
        depth: usize,
    ) -> anyhow::Result<Self> {
        let qos = cloud_qos(depth);
        let mut levels = Vec::with_capacity(names.len());
        for (n, name) in names {
            let topic = ctx.topic::<PointCloud2>(name, &qos)?;
            let publisher = ctx
                .node()
                .create_publisher::<PointCloud2>(&topic, Some(qos.clone()))
                .map_err(|e| anyhow!("publisher {name}: {e}"))?;
            levels.push((*n, name.clone(), publisher));
        }
        Ok(Self { node: ctx.node.clone(), levels, boxes: None })
    }

    /// Also publishes each detections frame's 3-D boxes on `name` (`~/detections_3d`), after
    /// its last level.
    pub fn with_boxes(
        mut self,
        ctx: &DdsContext,
        name: &str,
        depth: usize,
    ) -> anyhow::Result<Self> {
        let qos = cloud_qos(depth);
        let topic = ctx.topic::<Detection3DArray>(name, &qos)?;
        let publisher = ctx
            .node()
            .create_publisher::<Detection3DArray>(&topic, Some(qos))
            .map_err(|e| anyhow!("publisher {name}: {e}"))?;
        self.boxes = Some((name.to_owned(), publisher));
        Ok(self)
    }

    /// The boxes' topic, when there is one.
    pub fn boxes_topic(&self) -> Option<&str> {
        self.boxes.as_ref().map(|b| b.0.as_str())
    }

    /// Fully qualified topic names, coarse to fine.
    pub fn topics(&self) -> Vec<String> {
        self.levels.iter().map(|l| l.1.clone()).collect()
    }

    /// Matched subscriptions per level (counted by the spinner from discovery).
    pub fn subscription_counts(&self) -> Vec<usize> {
        let node = self.node.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        self.levels.iter().map(|l| l.2.get_subscription_count(&node)).collect()
    }
}

impl Sink for CloudPublishers {
    fn name(&self) -> &str {
        "dds"
    }

    fn active(&self) -> bool {
        self.subscription_counts().iter().any(|&n| n > 0)
    }

    fn level(&mut self, level: &Level<'_>) -> anyhow::Result<()> {
        // Matched by point count: the node may publish only some of the model's levels.
        if let Some((_, topic, publisher)) = self.levels.iter().find(|l| l.0 == level.size) {
            let cloud = match level.ids {
                Some(ids) => to_point_cloud2_with_ids(level.points, ids, level.header.clone()),
                None => to_point_cloud2(level.points, level.header.clone()),
            }
            .map_err(|e| anyhow!("{topic}: {e}"))?;
            // The error carries the whole message back; print only its description.
            publisher.publish(cloud).map_err(|e| anyhow!("{topic}: {e}"))?;
        }
        if let (Some(boxes), Some((topic, publisher))) = (level.boxes, &self.boxes) {
            publisher.publish(boxes.clone()).map_err(|e| anyhow!("{topic}: {e}"))?;
        }
        Ok(())
    }
}

/// An input topic of message type `M` (`image` or `image/compressed`).
pub struct InputSubscription<M> {
    topic: String,
    subscription: Subscription<M>,
}

/// The raw `image` input.
pub type ImageSubscription = InputSubscription<Image>;

impl<M: RosMessage + serde::de::DeserializeOwned + 'static> InputSubscription<M> {
    /// Subscribes `topic` (e.g. `image`), sensor-data QoS unless `reliable`.
    pub fn new(ctx: &DdsContext, topic: &str, reliable: bool) -> anyhow::Result<Self> {
        let qos = if reliable {
            sensor_data_qos().reliability(Reliability::Reliable { when_full: WhenFull::DEFAULT })
        } else {
            sensor_data_qos()
        };
        let t = ctx.topic::<M>(topic, &qos)?;
        let subscription = ctx
            .node()
            .create_subscription::<M>(&t, Some(qos))
            .map_err(|e| anyhow!("subscription {topic}: {e}"))?;
        Ok(Self { topic: topic.to_owned(), subscription })
    }

    pub fn topic(&self) -> &str {
        &self.topic
    }

    /// Drains what has arrived and returns the newest message (older ones are dropped).
    pub fn take_newest(&self) -> anyhow::Result<Option<(M, MessageInfo)>> {
        let mut newest = None;
        while let Some(m) = self.subscription.take().map_err(|e| anyhow!("{}: {e}", self.topic))? {
            newest = Some(m);
        }
        Ok(newest)
    }

    /// Waits for the next message until `stop` is set (checked every `tick`). `None`: stopped.
    /// A sample that does not deserialize comes back as `Some(Err(..))`; the stream goes on.
    pub fn next(
        &self,
        stop: &std::sync::atomic::AtomicBool,
        tick: std::time::Duration,
    ) -> Option<Result<(M, MessageInfo), ros2_client::ReadError>> {
        block_on_until(self.subscription.async_take(), stop, tick)
    }

    pub fn subscription(&self) -> &Subscription<M> {
        &self.subscription
    }
}

/// [`block_on`] that gives up when `stop` is set, looking at it at least every `tick`.
pub fn block_on_until<F: Future>(
    fut: F,
    stop: &std::sync::atomic::AtomicBool,
    tick: std::time::Duration,
) -> Option<F::Output> {
    let mut fut = pin!(fut);
    let waker = Waker::from(Arc::new(Unpark(thread::current())));
    let mut cx = std::task::Context::from_waker(&waker);
    loop {
        if let Poll::Ready(v) = fut.as_mut().poll(&mut cx) {
            return Some(v);
        }
        if stop.load(std::sync::atomic::Ordering::Relaxed) {
            return None;
        }
        thread::park_timeout(tick);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vars<'a>(kv: &'a [(&'a str, &'a str)]) -> impl Fn(&str) -> Option<String> + 'a {
        move |k| kv.iter().find(|(n, _)| *n == k).map(|(_, v)| (*v).to_owned())
    }

    #[test]
    fn environment_is_honoured() {
        assert_eq!(DdsOptions::from_vars(vars(&[])).expect("empty"), DdsOptions::default());
        let o = DdsOptions::from_vars(vars(&[
            ("ROS_DOMAIN_ID", "42"),
            ("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST"),
        ]))
        .expect("set");
        assert_eq!((o.domain_id, o.localhost_only), (42, true));
        assert!(
            DdsOptions::from_vars(vars(&[("ROS_LOCALHOST_ONLY", "1")]))
                .expect("legacy")
                .localhost_only
        );
        assert!(
            !DdsOptions::from_vars(vars(&[("ROS_LOCALHOST_ONLY", "0")]))
                .expect("off")
                .localhost_only
        );
        assert!(DdsOptions::from_vars(vars(&[("ROS_DOMAIN_ID", "x")])).is_err());
        assert!(DdsOptions::from_vars(vars(&[("ROS_DOMAIN_ID", "300")])).is_err());
    }

    #[test]
    fn names_split() {
        assert_eq!(split_name("/densepcr/points_1024"), ("/densepcr".into(), "points_1024".into()));
        assert_eq!(split_name("/image"), ("/".into(), "image".into()));
        assert_eq!(split_name("image"), (String::new(), "image".into()));
        assert_eq!(split_name("camera/image"), ("camera".into(), "image".into()));
    }

    #[test]
    fn names_resolve_to_the_dds_topics_ros_2_uses() {
        let dds = |ns: &str, topic: &str| {
            let node = NodeName::new(ns, "densepcr").expect("node name");
            resolve_name(ns, "densepcr", topic).expect("resolve").to_dds_name("rt", &node, "")
        };
        assert_eq!(dds("/", "~/points_1024"), "rt/densepcr/points_1024");
        assert_eq!(dds("/robot", "~/points_1024"), "rt/robot/densepcr/points_1024");
        assert_eq!(dds("/", "image"), "rt/image");
        assert_eq!(dds("/robot", "image"), "rt/robot/image");
        assert_eq!(dds("/robot", "camera/image"), "rt/robot/camera/image");
        assert_eq!(dds("/robot", "/image"), "rt/image");
        // The upstream quirk this works around.
        let root = NodeName::new("/", "densepcr").expect("node name");
        assert_eq!(Name::new("", "image").expect("name").to_dds_name("rt", &root, ""), "rt//image");
    }

    #[test]
    fn block_on_runs_a_future() {
        assert_eq!(block_on(async { 3 }), 3);
    }
}
