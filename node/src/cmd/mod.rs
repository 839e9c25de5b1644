//! The subcommands that run the node's runtime (`densepcr_node`): the live node, offline replay
//! and inference, the demo, the bag tools and the shared-memory echo. The ML workflow's commands
//! (data, train, eval, average, curves, info) are `densepcr_ml`'s; `main.rs` lists both.

pub mod bag;
pub mod demo;
pub mod infer;
pub mod node;
pub mod reexec;
pub mod replay;
pub mod shm_echo;
