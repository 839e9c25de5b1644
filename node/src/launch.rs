//! What a command line tells a node, parsed as rcl does: its name and namespace, its parameters
//! and its topic remaps. `densepcr node` runs with it; `replay` and `infer` take the same
//! `--ros-args` so they process frames exactly as the node given those arguments would.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{Context, Result};
use densepcr_model::net::checkpoint::Checkpoint;

use crate::input::InputSettings;
use crate::params::NodeParams;
use crate::pipeline::Pipeline;
use crate::ros_args::{self, RosArgs};
use crate::ros_node::Remap;

/// The node's name before `__node` remapping.
pub const NODE_NAME: &str = "densepcr";

/// A node's identity and parameters from its ROS arguments.
#[derive(Clone)]
pub struct Launch {
    pub ros: Arc<RosArgs>,
    /// Namespace and name after `__ns` / `__node` rules.
    pub namespace: String,
    pub name: String,
    pub params: NodeParams,
}

impl Launch {
    /// From parsed ROS arguments: node name, namespace and the parameters meant for it.
    pub fn new(ros: RosArgs) -> Result<Self> {
        let (namespace, name) = ros.resolve_node("/", NODE_NAME)?;
        let fqn = ros_args::node_fqn(&namespace, &name);
        let values = ros.parameters_for(&fqn);
        let params =
            NodeParams::from_values(&values).with_context(|| format!("parameters of {fqn}"))?;
        Ok(Self { ros: Arc::new(ros), namespace, name, params })
    }

    /// From the words after a command's `--ros-args` (`-p name:=value`, `--params-file F`,
    /// `-r from:=to`, …); none gives the node's defaults.
    pub fn from_ros_args(args: &[String]) -> Result<Self> {
        let argv = ["densepcr".to_owned(), "--ros-args".to_owned()]
            .into_iter()
            .chain(args.iter().cloned());
        let (rest, ros) = ros_args::split(argv).context("in the ROS arguments")?;
        if let Some(extra) = rest.get(1) {
            anyhow::bail!("unexpected argument {extra:?} among the ROS arguments");
        }
        for w in ros.warnings() {
            tracing::warn!("{w}");
        }
        Self::new(ros)
    }

    /// The fully qualified node name, which is also its private namespace (`~`).
    pub fn fqn(&self) -> String {
        ros_args::node_fqn(&self.namespace, &self.name)
    }

    /// The remap rules as the node applies them to a fully qualified topic name.
    pub fn remap(&self) -> Remap {
        let (rules, ns, name) = (self.ros.clone(), self.namespace.clone(), self.name.clone());
        Arc::new(move |fq: &str| {
            rules.resolve_topic(fq, &ns, &name).unwrap_or_else(|_| fq.to_owned())
        })
    }

    /// A topic name relative to the node's namespace (`image`), resolved and remapped.
    pub fn topic(&self, relative: &str) -> String {
        let ns = self.namespace.trim_end_matches('/');
        (self.remap())(&format!("{ns}/{relative}"))
    }

    /// The topic of level `points` (`~/points_<n>`), resolved and remapped.
    pub fn cloud_topic(&self, points: usize) -> String {
        self.private_topic(&format!("points_{points}"))
    }

    /// The node's model as a pipeline (`checkpoint`, else the `checkpoint` parameter, else the
    /// shipped model) configured by its parameters, with the input settings for that model:
    /// what `replay` and `infer` run frames through.
    pub fn pipeline(&self, checkpoint: Option<PathBuf>) -> Result<(Pipeline, InputSettings)> {
        let path = crate::ros_node::resolve_checkpoint(
            checkpoint.or_else(|| self.params.checkpoint_path()),
        )?;
        let ck =
            Checkpoint::load(&path, None).with_context(|| format!("loading {}", path.display()))?;
        let mut pipeline = Pipeline::new(ck.model()?);
        self.params.configure(&mut pipeline).context("in the node parameters")?;
        Ok((pipeline, InputSettings::from_params(&self.params).for_model(&ck.config)))
    }

    /// A topic in the node's private namespace (`~/detections_3d`), resolved and remapped.
    pub fn private_topic(&self, relative: &str) -> String {
        (self.remap())(&format!("{}/{relative}", self.fqn()))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    fn words(s: &str) -> Vec<String> {
        s.split_whitespace().map(str::to_owned).collect()
    }

    #[test]
    fn defaults_and_what_the_arguments_change() {
        let l = Launch::from_ros_args(&[]).unwrap();
        assert_eq!((l.fqn().as_str(), l.topic("image").as_str()), ("/densepcr", "/image"));
        assert_eq!(l.cloud_topic(1024), "/densepcr/points_1024");
        assert_eq!(l.params, NodeParams::default());
        let l = Launch::from_ros_args(&words(
            "-r __ns:=/robot -r __node:=recon -r image:=/camera/image_raw -p frame_id:=object -p levels:=[1024,16384]",
        ))
        .unwrap();
        assert_eq!(l.fqn(), "/robot/recon");
        assert_eq!(l.topic("image"), "/camera/image_raw");
        assert_eq!(l.cloud_topic(16384), "/robot/recon/points_16384");
        assert_eq!(
            (l.params.frame_id.as_str(), l.params.levels.as_slice()),
            ("object", &[1024, 16384][..])
        );
        let e = Launch::from_ros_args(&words("-p nope:=1")).err().expect("unknown parameter");
        assert!(format!("{e:#}").contains("unknown parameter \"nope\""), "{e:#}");
    }
}
