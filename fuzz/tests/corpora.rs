//! Every committed fuzz input, corpus and crash alike, through its target's body: a crash that
//! was found and fixed stays fixed, and the corpora keep covering what the fuzzer reached.
//! (`scripts/fuzz` grows and minimises the corpora; RELIABILITY.md has the figures.)

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};

type Body = fn(&[u8]);

const TARGETS: &[(&str, Body)] = &[
    ("cdr_image", densepcr_fuzz::cdr_image),
    ("cdr_compressed_image", densepcr_fuzz::cdr_compressed_image),
    ("cdr_pointcloud2", densepcr_fuzz::cdr_pointcloud2),
    ("cdr_detections", densepcr_fuzz::cdr_detections),
    ("image_raw", densepcr_fuzz::image_raw),
    ("image_compressed", densepcr_fuzz::image_compressed),
    ("ros_args", densepcr_fuzz::ros_args),
    ("params_yaml", densepcr_fuzz::params_yaml),
    ("bag_read", densepcr_fuzz::bag_read),
    ("bag_recover", densepcr_fuzz::bag_recover),
];

fn inputs(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = match std::fs::read_dir(dir) {
        Ok(rd) => rd.filter_map(Result::ok).map(|e| e.path()).filter(|p| p.is_file()).collect(),
        Err(_) => Vec::new(),
    };
    v.sort();
    v
}

fn replay(kind: &str, min_inputs: usize) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join(kind);
    let mut failures = Vec::new();
    for (name, body) in TARGETS {
        let files = inputs(&root.join(name));
        assert!(
            files.len() >= min_inputs,
            "{kind}/{name}: {} inputs, expected at least {min_inputs}",
            files.len()
        );
        for f in files {
            let data = std::fs::read(&f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
            if catch_unwind(AssertUnwindSafe(|| body(&data))).is_err() {
                failures.push(f.display().to_string());
            }
        }
    }
    assert!(failures.is_empty(), "inputs that panic:\n{}", failures.join("\n"));
}

#[test]
fn corpora_run_clean() {
    // Seeded from the golden fixtures and the sample bag, then minimised: never near empty.
    replay("corpus", 5);
}

#[test]
fn crash_inputs_stay_fixed() {
    // Not every target has had a crash; those that did keep each input here.
    replay("regressions", 0);
}

#[test]
fn every_fuzz_target_has_a_body_here() {
    let bins = inputs(&Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz_targets"));
    let mut names: Vec<String> = bins
        .iter()
        .filter_map(|p| p.file_stem())
        .map(|s| s.to_string_lossy().into_owned())
        .collect();
    names.sort();
    let mut ours: Vec<String> = TARGETS.iter().map(|(n, _)| (*n).to_owned()).collect();
    ours.sort();
    assert_eq!(names, ours);
}
