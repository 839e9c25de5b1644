//! DDS on loopback only: the node's cloud publishers reach a ros2-client subscriber in this
//! process. Every participant here is built with `localhost_only` (RustDDS
//! `with_only_networks([127.0.0.1])`), on a domain id drawn from the process id.
#![allow(clippy::expect_used, clippy::unwrap_used)] // test code: a panic is a failed test

use std::time::{Duration, Instant};

use densepcr_msgs::builtin_interfaces::Time;
use densepcr_msgs::sensor_msgs::PointCloud2;
use densepcr_msgs::std_msgs::Header;
use densepcr_node::dds::{CloudPublishers, DdsContext, DdsOptions, cloud_qos, dds_type_name};
use densepcr_node::pipeline::{Level, Sink};
use ros2_client::Subscription;

const DISCOVERY: Duration = Duration::from_secs(10);

/// 100..=199, different per test process (and per test via `offset`), within DDS's 0..=232.
fn domain(_offset: u16) -> u16 {
    // A domain no other test process holds (densepcr_tests::dds_domain).
    densepcr_tests::dds_domain()
}

fn loopback(domain_id: u16, node_name: &str) -> anyhow::Result<DdsContext> {
    DdsContext::new(
        DdsOptions::default().domain_id(domain_id).node_name(node_name).localhost_only(true),
    )
}

fn points(n: usize) -> Vec<[f32; 3]> {
    (0..n).map(|i| [i as f32, -(i as f32), 0.5]).collect()
}

#[test]
fn cloud_levels_arrive_over_loopback() {
    let d = domain(0);
    let node = loopback(d, "densepcr").expect("node context");
    let listener = loopback(d, "listener").expect("listener context");
    assert_eq!(node.domain_id(), d);

    let mut sink = CloudPublishers::new(&node, &CloudPublishers::LEVELS, 1).expect("publishers");
    assert_eq!(
        sink.topics(),
        ["/densepcr/points_1024", "/densepcr/points_4096", "/densepcr/points_16384"]
    );

    let subs: Vec<Subscription<PointCloud2>> = sink
        .topics()
        .iter()
        .map(|t| {
            let topic = listener.topic::<PointCloud2>(t, &cloud_qos(5)).expect("topic");
            assert_eq!(dds_type_name(&topic), "sensor_msgs::msg::dds_::PointCloud2_");
            listener
                .node()
                .create_subscription::<PointCloud2>(&topic, Some(cloud_qos(5)))
                .expect("subscription")
        })
        .collect();

    // Discovery: every level matched (bounded).
    let start = Instant::now();
    while sink.subscription_counts().contains(&0) {
        assert!(
            start.elapsed() < DISCOVERY,
            "no match after {DISCOVERY:?}: {:?}",
            sink.subscription_counts()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(sink.active());
    eprintln!("matched after {:?}", start.elapsed());

    let header = Header {
        stamp: Time { sec: 1_700_000_000, nanosec: 123_456_789 },
        frame_id: "camera".into(),
    };
    for (index, &n) in CloudPublishers::LEVELS.iter().enumerate() {
        let pts = points(n);
        let level = Level::single(index, &pts, &header, 3);
        sink.level(&level).expect("publish");
    }

    let got = receive_one_each(&subs);

    let mut stamps = Vec::new();
    for ((cloud, info), &n) in got.into_iter().flatten().zip(&CloudPublishers::LEVELS) {
        assert_eq!(cloud.width as usize, n);
        assert_eq!(cloud.height, 1);
        assert_eq!(cloud.data.len(), n * cloud.point_step as usize);
        assert_eq!(cloud.header, header);
        // The last point survives the wire.
        let o = (n - 1) * cloud.point_step as usize;
        let x = f32::from_le_bytes(cloud.data[o..o + 4].try_into().expect("4 bytes"));
        assert_eq!(x, (n - 1) as f32);
        stamps.push(info.source_timestamp().expect("source timestamp"));
    }
    // Coarse before fine: each level was written before the next one.
    assert!(stamps.windows(2).all(|w| w[0] <= w[1]), "source stamps out of order: {stamps:?}");

    // A level of a size no publisher has (one the `levels` parameter left out) is skipped, and
    // nothing goes out on the other topics.
    let pts = points(10);
    for index in [0, 7] {
        assert!(sink.level(&Level::single(index, &pts, &header, 4)).is_ok());
    }
    std::thread::sleep(Duration::from_millis(300));
    for sub in &subs {
        assert!(sub.take().expect("take").is_none(), "a skipped level was published");
    }
}

#[test]
fn nobody_listening_is_inactive() {
    let node = loopback(domain(1), "densepcr").expect("node context");
    let sink = CloudPublishers::new(&node, &CloudPublishers::LEVELS, 1).expect("publishers");
    std::thread::sleep(Duration::from_millis(300));
    assert!(!sink.active());
}

/// Waits (bounded) until every cloud topic has a matched subscription.
/// One message from each subscription, waiting up to `DISCOVERY` for all of them.
fn receive_one_each(
    subs: &[Subscription<PointCloud2>],
) -> Vec<Option<(PointCloud2, ros2_client::MessageInfo)>> {
    let mut got: Vec<Option<(PointCloud2, ros2_client::MessageInfo)>> =
        subs.iter().map(|_| None).collect();
    let start = Instant::now();
    while got.iter().any(Option::is_none) {
        assert!(
            start.elapsed() < DISCOVERY,
            "received only {:?}",
            got.iter().map(Option::is_some).collect::<Vec<_>>()
        );
        for (slot, sub) in got.iter_mut().zip(subs) {
            if slot.is_none() {
                *slot = sub.take().expect("take");
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    eprintln!("received after {:?}", start.elapsed());
    got
}

fn wait_matched(sink: &CloudPublishers) {
    let start = Instant::now();
    while sink.subscription_counts().contains(&0) {
        assert!(
            start.elapsed() < DISCOVERY,
            "no match after {DISCOVERY:?}: {:?}",
            sink.subscription_counts()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn pipeline_publishes_every_level_coarse_to_fine() {
    use candle_core::{DType, Device};
    use candle_nn::{VarBuilder, VarMap};
    use densepcr_model::net::{Config, DensePcr};
    const INPUT_LEN: usize = densepcr_model::net::INPUT_SIDE * densepcr_model::net::INPUT_SIDE * 3;
    use densepcr_node::pipeline::{Frame, Pipeline};

    let d = domain(2);
    let node = loopback(d, "densepcr").expect("node context");
    let listener = loopback(d, "listener").expect("listener context");
    let sink = CloudPublishers::new(&node, &CloudPublishers::LEVELS, 1).expect("publishers");
    let subs: Vec<Subscription<PointCloud2>> = sink
        .topics()
        .iter()
        .map(|t| {
            let topic = listener.topic::<PointCloud2>(t, &cloud_qos(5)).expect("topic");
            listener
                .node()
                .create_subscription::<PointCloud2>(&topic, Some(cloud_qos(5)))
                .expect("subscription")
        })
        .collect();
    wait_matched(&sink);

    let vm = VarMap::new();
    let model = DensePcr::new(
        &Config::paper_div(8),
        VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu),
    )
    .expect("model");
    let mut pipeline = Pipeline::new(model);
    pipeline.add_sink(Box::new(sink));
    assert!(pipeline.wanted());
    let header = Header { stamp: Time { sec: 42, nanosec: 7 }, frame_id: "camera_optical".into() };
    let frame = Frame {
        header: header.clone(),
        sequence: 1,
        input: (0..INPUT_LEN).map(|i| (i % 251) as f32).collect(),
        ..Frame::default()
    };
    pipeline.process(&frame).expect("process");
    assert_eq!(pipeline.sink_errors, [("dds".to_owned(), 0)]);

    let got = receive_one_each(&subs);
    let mut stamps = Vec::new();
    for ((cloud, info), &n) in got.into_iter().flatten().zip(&CloudPublishers::LEVELS) {
        assert_eq!((cloud.width as usize, cloud.height), (n, 1));
        assert_eq!(cloud.header, header);
        stamps.push(info.source_timestamp().expect("source timestamp"));
    }
    assert!(stamps.windows(2).all(|w| w[0] <= w[1]), "source stamps out of order: {stamps:?}");
}

#[test]
fn image_subscription_takes_the_newest() {
    use densepcr_msgs::sensor_msgs::Image;
    use densepcr_node::dds::ImageSubscription;

    let d = domain(3);
    let node = loopback(d, "densepcr").expect("node context");
    let camera = loopback(d, "camera").expect("camera context");
    let images = ImageSubscription::new(&node, "image", false).expect("image subscription");
    // A reliable camera publisher matches the best-effort subscription.
    let topic = camera.topic::<Image>("/image", &cloud_qos(1)).expect("topic");
    assert_eq!(dds_type_name(&topic), "sensor_msgs::msg::dds_::Image_");
    let publisher =
        camera.node().create_publisher::<Image>(&topic, Some(cloud_qos(1))).expect("publisher");

    let start = Instant::now();
    while publisher.get_subscription_count(&camera.node()) == 0 {
        assert!(start.elapsed() < DISCOVERY, "image subscription not matched");
        std::thread::sleep(Duration::from_millis(50));
    }
    let image = |sec: i32| Image {
        header: Header { stamp: Time { sec, nanosec: 0 }, frame_id: "camera".into() },
        height: 128,
        width: 128,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: 128 * 3,
        data: vec![sec as u8; 128 * 128 * 3],
    };
    for sec in 1..=3 {
        publisher.publish(image(sec)).map_err(|e| e.to_string()).expect("publish");
    }
    // Give all three time to arrive, then only the newest is returned.
    let start = Instant::now();
    let mut newest = None;
    while start.elapsed() < Duration::from_secs(2) {
        if let Some((m, _)) = images.take_newest().expect("take") {
            newest = Some(m);
            if newest.as_ref().is_some_and(|m: &Image| m.header.stamp.sec == 3) {
                break;
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let newest = newest.expect("an image arrived");
    assert_eq!(newest, image(3));
    assert!(images.take_newest().expect("take").is_none());
}
