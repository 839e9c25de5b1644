//! The fixed split rule on known ids (expected values computed once with Python's hashlib,
//! `hashlib.sha256(id.encode()).digest()[0] % 5 == 0`), the validation hold-out, and the dataset
//! API keeping test models out of training.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;

use densepcr_model::data::cache::{
    BuildParams, FORMAT_VERSION, MANIFEST_FILE, Manifest, ManifestEntry,
};
use densepcr_model::data::split::{is_validation, model_dir_name};
use densepcr_model::data::{DataError, Dataset, Part, Split, split_of};

/// (id, sha256(id)[0]) from Python.
const KNOWN: &[(&str, u8)] = &[
    ("Blend Swap CC-0#armchair", 204),
    ("Blend Swap CC-0#bed1", 147),
    ("Blend Swap CC-0#bed2", 140),
    ("Blend Swap CC-0#cosmeticsPot", 165),
    ("Blend Swap CC-0#flowerBox", 90),
    ("Blend Swap CC-0#mofx_mailbox", 60),
    ("Blend Swap CC-0#bedsideTable2", 81),
    ("Scopia#bathroom3", 248),
    ("Kator Legaz#screen-door", 135),
    ("Reallusion#female01", 79),
    ("procedural#0#0", 213),
    ("procedural#0#1", 50),
    ("procedural#0#2", 92),
    ("procedural#0#3", 20),
    ("procedural#0#9", 80),
    ("procedural#0#8", 3),
    ("chairs/a.obj", 48),
    ("Bill 10€", 37),
    ("café#1", 91),
    ("", 227),
];

#[test]
fn split_rule_on_known_ids() {
    for &(id, byte) in KNOWN {
        let expected = if byte % 5 == 0 { Split::Test } else { Split::Train };
        assert_eq!(split_of(id), expected, "id {id:?} (first byte {byte})");
    }
    // Spelled out for the ones that matter most.
    assert_eq!(split_of("Blend Swap CC-0#armchair"), Split::Train);
    assert_eq!(split_of("Blend Swap CC-0#bed2"), Split::Test);
    assert_eq!(split_of("Kator Legaz#screen-door"), Split::Test);
    assert_eq!(split_of("procedural#0#1"), Split::Test);
    assert_eq!(split_of("procedural#0#0"), Split::Train);
}

#[test]
fn folder_names_are_hash_prefixes() {
    // hashlib.sha256(id.encode()).hexdigest()[:16]
    assert_eq!(model_dir_name("Blend Swap CC-0#armchair"), "cc083852b46e8fdf");
    assert_eq!(model_dir_name("Bill 10€"), "2503ace3efc89582");
    assert_eq!(model_dir_name(""), "e3b0c44298fc1c14");
}

#[test]
fn validation_hold_out_is_deterministic_and_nested() {
    let ids: Vec<String> = (0..2000).map(|i| format!("procedural#7#{i}")).collect();
    let at = |f: f64| ids.iter().filter(|id| is_validation(id, f)).count();
    assert_eq!(at(0.0), 0);
    assert_eq!(at(1.0), ids.len());
    let n = at(0.1);
    assert!((150..=250).contains(&n), "10 % of 2000 held out, got {n}");
    for id in &ids {
        if is_validation(id, 0.05) {
            assert!(is_validation(id, 0.1), "hold-out not nested for {id}");
        }
        assert_eq!(is_validation(id, 0.1), is_validation(id, 0.1));
    }
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("densepcr-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn entry(id: &str, split: Split) -> ManifestEntry {
    ManifestEntry {
        id: id.into(),
        dir: model_dir_name(id),
        name: id.into(),
        category: "thing".into(),
        split,
        creator: String::new(),
        license: String::new(),
        views: 2,
        points: 1024,
    }
}

fn write_manifest(dir: &std::path::Path, models: Vec<ManifestEntry>) {
    let m = Manifest {
        format: FORMAT_VERSION,
        source: "test".into(),
        build: BuildParams::default(),
        models,
        failed: Vec::new(),
    };
    std::fs::write(dir.join(MANIFEST_FILE), serde_json::to_string(&m).unwrap()).unwrap();
}

#[test]
fn train_set_never_yields_a_test_item() {
    let dir = tmp("split-train");
    let ids: Vec<String> = (0..300).map(|i| format!("procedural#0#{i}")).collect();
    write_manifest(&dir, ids.iter().map(|id| entry(id, split_of(id))).collect());
    let ds = Dataset::open(&dir).unwrap();
    let n_test = ids.iter().filter(|id| split_of(id) == Split::Test).count();
    assert!(n_test > 30 && n_test < 100, "about a fifth are test: {n_test}");
    for frac in [0.0, 0.1, 0.5] {
        let train = ds.train(frac).unwrap();
        let val = ds.validation(frac).unwrap();
        assert_eq!(train.part(), Part::Train);
        assert!(
            train.items().iter().all(|i| i.split() == Split::Train),
            "a test item in the train set"
        );
        assert!(
            val.items().iter().all(|i| i.split() == Split::Train),
            "a test item in the validation set"
        );
        assert!(
            train.items().iter().all(|i| !val.items().iter().any(|v| v.id() == i.id())),
            "train ∩ val ≠ ∅"
        );
        assert_eq!(train.len() + val.len() + n_test, ids.len());
    }
    let test = ds.test();
    assert_eq!(test.part(), Part::Test);
    assert_eq!(test.len(), n_test);
    assert!(test.items().iter().all(|i| i.split() == Split::Test));
    // Every index a training loop can ask for is a train model; past the end is an error, not a
    // test model.
    let train = ds.train(0.1).unwrap();
    assert!(train.points(train.len(), 1024).is_err());
    assert!(ds.train(1.5).is_err());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_manifest_that_mislabels_a_test_model_is_refused() {
    let dir = tmp("split-tamper");
    // "Kator Legaz#screen-door" is test by the rule; the manifest claims train.
    write_manifest(
        &dir,
        vec![
            entry("Blend Swap CC-0#armchair", Split::Train),
            entry("Kator Legaz#screen-door", Split::Train),
        ],
    );
    match Dataset::open(&dir) {
        Err(DataError::Cache { reason, .. }) => assert!(reason.contains("screen-door"), "{reason}"),
        other => panic!("expected a refusal, got {other:?}"),
    }
    let _ = std::fs::remove_dir_all(&dir);
}
