//! `densepcr node` as a process: argument errors are clear and exit non-zero before touching
//! the network; SIGINT and SIGTERM stop a running node within a second with exit 0.
#![allow(clippy::expect_used, clippy::unwrap_used)] // test helpers: a panic is a failed test

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use candle_core::{DType, Device};
use candle_nn::{VarBuilder, VarMap};
use densepcr_model::net::checkpoint::{StoredDtype, save};
use densepcr_model::net::{Config, DensePcr};

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_densepcr"));
    c.env("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST").env("ROS_DOMAIN_ID", domain().to_string()).env_remove("RUST_LOG");
    c
}

fn domain() -> u16 {
    100 + (std::process::id() as u16 % 7) * 13 % 100
}

fn checkpoint() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("densepcr-node-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp dir");
    let path = dir.join("model.safetensors");
    if !path.exists() {
        let cfg = Config::paper_div(8);
        let vm = VarMap::new();
        DensePcr::new(&cfg, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).expect("model");
        save(&vm, &cfg, &BTreeMap::new(), StoredDtype::F32, &path).expect("save");
    }
    path
}

fn fails_with(args: &[&str], want: &str) {
    let out = bin().arg("node").args(args).output().expect("runs");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
    assert!(err.contains(want), "{args:?}: {err:?} lacks {want:?}");
}

#[test]
fn bad_arguments_and_parameters_are_named() {
    fails_with(&["--ros-args", "-p", "imgae_transport:=raw"], "unknown parameter \"imgae_transport\"");
    fails_with(&["--ros-args", "-p", "image_transport:=theora"], "not raw or compressed");
    fails_with(&["--ros-args", "-p"], "-p");
    fails_with(&["--ros-args", "--frobnicate"], "--frobnicate");
    fails_with(&["--ros-args", "-r", "__ns:=bad//ns"], "namespace");
    fails_with(&["extra"], "unexpected argument \"extra\"");
    fails_with(&["--ros-args", "--params-file", "/nonexistent/params.yaml"], "/nonexistent/params.yaml");
    fails_with(&["--ros-args", "-p", "checkpoint:=/nonexistent/model.safetensors"], "/nonexistent/model.safetensors");
    let ck = format!("checkpoint:={}", checkpoint().display());
    fails_with(&["--ros-args", "-p", &ck, "-p", "levels:=[2048]"], "2048 is not a level");
}

/// Starts a node, waits for its "up" line, sends `signal`, and checks it exits 0 within 1 s.
fn stops_on(signal: &str) {
    let ck = checkpoint();
    let mut child = bin()
        .args(["node", "--ros-args", "-p", &format!("checkpoint:={}", ck.display()), "-p", "iceoryx2:=false", "-r", &format!("__node:=densepcr_{}", signal.to_lowercase())])
        .stderr(Stdio::piped())
        .spawn()
        .expect("node starts");
    let stderr = child.stderr.take().expect("stderr");
    let mut lines = BufReader::new(stderr).lines();
    let start = Instant::now();
    let mut seen = Vec::new();
    loop {
        let line = lines.next().expect("node printed its up line").expect("utf-8");
        seen.push(line.clone());
        if line.contains("up:") {
            break;
        }
        assert!(start.elapsed() < Duration::from_secs(60), "{seen:?}");
    }
    assert!(seen.last().is_some_and(|l| l.contains(&format!("/densepcr_{}", signal.to_lowercase()))), "{seen:?}");
    let pid = child.id().to_string();
    let sent = Instant::now();
    assert!(Command::new("kill").args([&format!("-{signal}"), &pid]).status().expect("kill").success());
    let deadline = Instant::now() + Duration::from_secs(5);
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait") {
            break s;
        }
        assert!(Instant::now() < deadline, "node still running 5 s after SIG{signal}");
        std::thread::sleep(Duration::from_millis(10));
    };
    let took = sent.elapsed();
    let rest: Vec<String> = lines.map_while(Result::ok).collect();
    assert_eq!(status.code(), Some(0), "SIG{signal}: {rest:?}");
    assert!(!rest.iter().any(|l| l.contains("panicked")), "{rest:?}");
    // Behaviour, not a benchmark: "within a second" is the contract users script against.
    assert!(took < Duration::from_secs(1), "SIG{signal} took {took:?}");
}

#[test]
fn sigint_stops_the_node_cleanly() {
    stops_on("INT");
}

#[test]
fn sigterm_stops_the_node_cleanly() {
    stops_on("TERM");
}
