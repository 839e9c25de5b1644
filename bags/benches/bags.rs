//! Record and read throughput at the node's finest level (16384-point PointCloud2, 262 KB).
//! `cargo bench -p densepcr-bags` (BENCHMARKS.md has the numbers).
#![allow(clippy::expect_used, clippy::unwrap_used)] // benchmark and test code: a panic is a failed run

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use densepcr_bags::qos::Qos;
use densepcr_bags::write::Compression;
use densepcr_bags::{Bag, BagWriter, Kind, WriterOptions};
use densepcr_msgs::builtin_interfaces::Time;
use densepcr_msgs::cloud::to_point_cloud2;
use densepcr_msgs::std_msgs::Header;

const CLOUDS: u64 = 64;

fn cloud(i: u64) -> densepcr_msgs::sensor_msgs::PointCloud2 {
    // Network-like values: no long runs for the compressor to find.
    let pts: Vec<[f32; 3]> = (0..16384u64)
        .map(|k| {
            let x = ((k * 2654435761 + i) % 1_000_003) as f32 / 1_000_003.0 - 0.5;
            [x, (x * 7.3).sin() * 0.5, (x * 3.1).cos() * 0.5]
        })
        .collect();
    to_point_cloud2(
        &pts,
        Header { stamp: Time::from_nanos(i as i64 * 33_000_000), frame_id: "object".into() },
    )
    .expect("cloud")
}

fn bench(c: &mut Criterion) {
    let dir = std::env::temp_dir().join(format!("densepcr-bags-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let clouds: Vec<_> = (0..CLOUDS).map(cloud).collect();
    let bytes = densepcr_msgs::cdr::encode(&clouds[0]).expect("cdr").len() as u64 * CLOUDS;
    let mut g = c.benchmark_group("record_16384");
    g.sample_size(10);
    g.throughput(Throughput::Bytes(bytes));
    for (name, compression) in
        [("zstd", Compression::Zstd), ("lz4", Compression::Lz4), ("none", Compression::None)]
    {
        let path = dir.join(format!("{name}.mcap"));
        g.bench_function(name, |b| {
            b.iter(|| {
                let mut w = BagWriter::create(
                    &path,
                    WriterOptions { compression, ..WriterOptions::default() },
                )
                .expect("create");
                let t = w
                    .add_topic("/densepcr/points_16384", Kind::PointCloud2, &[Qos::reliable(5)])
                    .expect("topic");
                for (i, m) in clouds.iter().enumerate() {
                    w.write(t, m, i as u64).expect("write");
                }
                w.finish().expect("finish")
            })
        });
    }
    g.finish();
    let mut g = c.benchmark_group("read_16384");
    g.sample_size(10);
    g.throughput(Throughput::Bytes(bytes));
    for name in ["zstd", "lz4", "none"] {
        let path = dir.join(format!("{name}.mcap"));
        g.bench_function(name, |b| {
            b.iter(|| {
                let bag = Bag::open(&path).expect("open");
                bag.payloads(None).filter(Result::is_ok).count()
            })
        });
    }
    g.finish();
    let _ = std::fs::remove_dir_all(&dir);
}

criterion_group!(benches, bench);
criterion_main!(benches);
