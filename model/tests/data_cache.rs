//! The cache: a procedural set of 3 models × 2 views; files, manifest, resumable rebuild, and
//! reading it back through the dataset API.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;
use std::sync::Mutex;

use densepcr_model::data::cache::{
    BuildOptions, BuildParams, MANIFEST_FILE, ModelOutcome, build_cache, read_cameras,
    read_manifest, read_meta,
};
use densepcr_model::data::sample::read_points;
use densepcr_model::data::split::model_dir_name;
use densepcr_model::data::{BuildEvent, Dataset, MeshSource, ProceduralSource, Split};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("densepcr-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn params() -> BuildParams {
    BuildParams {
        views: 2,
        points: 4096,
        surface_samples: 12_000,
        supersample: 3,
        ..BuildParams::default()
    }
}

fn build(
    src: &ProceduralSource,
    out: &std::path::Path,
    params: BuildParams,
) -> (densepcr_model::data::BuildReport, Vec<String>) {
    let events = Mutex::new(Vec::new());
    let opts = BuildOptions { out_dir: out.to_path_buf(), params, limit: None };
    let report = build_cache(src, &opts, &|ev| {
        let s = match ev {
            BuildEvent::Started { total, .. } => format!("start {total}"),
            BuildEvent::Finished { id, outcome, .. } => match outcome {
                ModelOutcome::Built { .. } => format!("built {id}"),
                ModelOutcome::Skipped => format!("skipped {id}"),
                ModelOutcome::Failed { error } => format!("failed {id}: {error}"),
            },
        };
        events.lock().unwrap().push(s);
    })
    .unwrap();
    (report, events.into_inner().unwrap())
}

#[test]
fn build_resume_and_read_back() {
    let out = tmp("cache");
    let src = ProceduralSource::new(0, 3);
    let ids: Vec<String> = src.models().iter().map(|m| m.id.clone()).collect();
    assert_eq!(ids, ["procedural#0#0", "procedural#0#1", "procedural#0#2"]);

    let (report, events) = build(&src, &out, params());
    assert_eq!(report.built.len(), 3, "{events:?}");
    assert_eq!(events[0], "start 3");
    assert_eq!(events.iter().filter(|e| e.starts_with("built")).count(), 3);
    for id in &ids {
        let dir = out.join(model_dir_name(id));
        assert!(dir.join("points.safetensors").is_file());
        assert!(dir.join("views/00.png").is_file() && dir.join("views/01.png").is_file());
        assert!(!dir.join("views/02.png").exists());
        let meta = read_meta(&dir).unwrap();
        assert_eq!(&meta.info.id, id);
        assert_eq!(meta.split, densepcr_model::data::split_of(id));
        assert_eq!(meta.info.source, "procedural");
        assert_eq!(meta.info.license, "CC0-1.0");
        assert_eq!(meta.build, params());
        let cams = read_cameras(&dir).unwrap();
        assert_eq!(cams.views.len(), 2);
        assert_eq!(cams.views[1].file, "views/01.png");
        let m = cams.views[0].camera.as_ref().unwrap().world_to_camera;
        assert_eq!(m[3], [0.0, 0.0, 0.0, 1.0]);
        assert_eq!(read_points(&dir.join("points.safetensors"), None).unwrap().len(), 4096);
    }
    // No temp folders left behind.
    let leftovers: Vec<_> = std::fs::read_dir(&out)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with(".tmp"))
        .collect();
    assert!(leftovers.is_empty());

    let manifest = read_manifest(&out).unwrap();
    assert_eq!(manifest.source, "procedural-0");
    assert_eq!(manifest.models.len(), 3);
    assert!(manifest.failed.is_empty());
    let m1 = &manifest.models[1];
    assert_eq!(
        (m1.id.as_str(), m1.dir.as_str(), m1.split),
        ("procedural#0#1", model_dir_name("procedural#0#1").as_str(), Split::Test)
    );
    assert_eq!(manifest.models[0].split, Split::Train);
    assert_eq!((m1.views, m1.points), (2, 4096));
    let text = std::fs::read_to_string(out.join(MANIFEST_FILE)).unwrap();
    assert!(text.contains("\"split\": \"test\"") && text.contains("\"category\""));

    // Rebuild: everything is complete, nothing is redone.
    let before = std::fs::read(out.join(model_dir_name(&ids[0])).join("views/00.png")).unwrap();
    let (again, events) = build(&src, &out, params());
    assert_eq!((again.built.len(), again.skipped), (0, 3), "{events:?}");
    assert_eq!(read_manifest(&out).unwrap(), manifest);

    // A model whose meta.json is gone (an interrupted write) is redone, identically.
    let d0 = out.join(model_dir_name(&ids[0]));
    std::fs::remove_file(d0.join("meta.json")).unwrap();
    let (third, _) = build(&src, &out, params());
    assert_eq!((third.built.len(), third.skipped), (1, 2));
    assert_eq!(std::fs::read(d0.join("views/00.png")).unwrap(), before, "deterministic rebuild");

    // Different parameters rebuild.
    let (fourth, _) = build(&src, &out, BuildParams { seed: 5, ..params() });
    assert_eq!(fourth.built.len(), 3);
    let (_, _) = build(&src, &out, params());

    // Reading back: train has procedural#0#0 and #2, test has #1.
    let ds = Dataset::open(&out).unwrap();
    let train = ds.train(0.0).unwrap();
    let ids_train: Vec<&str> = train.items().iter().map(|i| i.id()).collect();
    assert_eq!(ids_train, ["procedural#0#0", "procedural#0#2"]);
    let p16 = train.points(0, 4096).unwrap();
    let p1 = train.points(0, 1024).unwrap();
    assert_eq!(&p16[..1024], &p1[..]);
    assert!(train.points(0, 16384).is_err(), "only 4096 stored");
    let img = train.view(1, 1).unwrap();
    assert_eq!(img.len(), 128 * 128 * 3);
    assert!(img.iter().all(|&v| (0.0..=255.0).contains(&v)));
    assert!(img.contains(&255.0) && img.iter().any(|&v| v < 250.0));
    assert!(train.view(0, 2).is_err());
    assert_eq!(train.camera(0, 1).unwrap().width, 128);
    let test = ds.test();
    assert_eq!(test.items()[0].id(), "procedural#0#1");
    assert_eq!(test.points(0, 4096).unwrap().len(), 4096);
    let _ = std::fs::remove_dir_all(&out);
}
