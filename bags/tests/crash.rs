//! A recorder killed with SIGKILL mid-run: every message of every complete chunk comes back
//! through `recover`, and the recovered bag is valid.
#![allow(clippy::expect_used, clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use std::io::{BufRead, BufReader, Write};
use std::process::{Command, Stdio};

use common::*;
use densepcr_bags::qos::Qos;
use densepcr_bags::repair::{Severity, check, recover};
use densepcr_bags::{Bag, BagWriter, Kind, Payload, WriterOptions};

const CHILD_ENV: &str = "DENSEPCR_BAGS_CRASH_CHILD";
const FLUSH_EVERY: u64 = 7;

/// The child: records images forever, printing how many are on disk after each flush. A no-op
/// unless the parent test started it.
#[test]
fn crash_child_recorder() {
    let Some(out) = std::env::var_os(CHILD_ENV) else { return };
    let mut w = BagWriter::create(
        std::path::Path::new(&out),
        WriterOptions { chunk_size: 2048, ..WriterOptions::default() },
    )
    .expect("create");
    let t = w.add_topic("/camera/image_raw", Kind::Image, &[Qos::sensor_data()]).expect("topic");
    let mut stdout = std::io::stdout();
    for i in 0.. {
        w.write(t, &image(i), log_time(i)).expect("write");
        if (i + 1) % FLUSH_EVERY == 0 {
            w.flush().expect("flush");
            let _ = writeln!(stdout, "flushed {}", i + 1);
            let _ = stdout.flush();
        }
    }
}

#[test]
fn sigkilled_recorder_is_recovered() {
    let dir = scratch("crash");
    let raw = dir.join("killed.mcap");
    let mut child = Command::new(std::env::current_exe().expect("exe"))
        .args(["crash_child_recorder", "--exact", "--nocapture", "--test-threads=1"])
        .env(CHILD_ENV, &raw)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn child");
    let mut flushed = 0;
    let lines = BufReader::new(child.stdout.take().expect("stdout"));
    for line in lines.lines() {
        let line = line.expect("line");
        if let Some(n) = line.strip_prefix("flushed ") {
            flushed = n.trim().parse().expect("count");
            if flushed >= 20 * FLUSH_EVERY {
                break;
            }
        }
    }
    // std's kill() is SIGKILL on Unix: no destructor, no summary, no metadata.
    child.kill().expect("kill");
    let _ = child.wait();
    assert!(flushed >= 20 * FLUSH_EVERY, "child stopped early");

    let killed = Bag::open(&raw).expect("a killed file still opens");
    assert!(!killed.complete());
    assert!(killed.message_count() >= flushed);

    let fixed = dir.join("recovered.mcap");
    let report = recover(&raw, &fixed, WriterOptions::default()).expect("recover");
    assert!(report.saved >= flushed, "saved {} < flushed {flushed}", report.saved);
    assert_eq!(report.lost, None, "a killed recorder leaves no count of what it lost");
    assert_eq!(report.stops.len(), 1);

    let bag = Bag::open(&fixed).expect("recovered opens");
    assert!(bag.complete());
    let errors: Vec<_> =
        check(&bag).into_iter().filter(|f| f.severity == Severity::Error).collect();
    assert!(errors.is_empty(), "{errors:#?}");
    let distro_errors = densepcr_bags::distro::errors(&bag);
    assert!(distro_errors.is_empty(), "{distro_errors:#?}");
    // Exactly the first `saved` images, in order, intact.
    let mut n = 0;
    for p in bag.payloads(None) {
        let (m, p) = p.expect("decodes");
        assert_eq!(p, Payload::Image(image(n)));
        assert_eq!(m.log_time, log_time(n));
        n += 1;
    }
    assert_eq!(n, report.saved);
    // A second recovery of a good bag loses nothing and says so.
    let again =
        recover(&fixed, &dir.join("again.mcap"), WriterOptions::default()).expect("recover again");
    assert_eq!((again.saved, again.lost), (report.saved, Some(0)));
}
