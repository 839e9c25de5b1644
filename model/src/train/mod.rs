//! Training: the paper's schedule, a resumable Adam, and the loop's state on disk.

pub mod adam;
pub mod average;
pub mod clock;
pub mod schedule;

pub use adam::{Adam, AdamConfig};
pub use schedule::{Batch, Stage, stage_loss, trained_vars};
pub mod state;

pub use state::{
    BatchSource, StateMeta, StepReport, TrainOptions, train, train_with_validation, validate,
};
