//! Our log lines also go to `/rosout`, as an rcl node's do: a `tracing` layer that forwards
//! events of the densepcr crates to the running node's rosout writer.
//!
//! The layer is installed once (in `main`) and forwards only while a node is up; ros2-client's
//! `rosout_raw` echoes each line back into `tracing` under its own target, which this layer
//! ignores, so nothing loops.

use std::sync::{Mutex, PoisonError};

use ros2_client::log::LogLevel;
use ros2_client::{NodeLoggingHandle, RosoutRaw};
use tracing::field::{Field, Visit};
use tracing::{Event, Level, Subscriber};
use tracing_subscriber::layer::{Context, Layer};

static HANDLE: Mutex<Option<NodeLoggingHandle>> = Mutex::new(None);

/// Starts forwarding to this node's `/rosout`.
pub fn install(handle: NodeLoggingHandle) {
    *HANDLE.lock().unwrap_or_else(PoisonError::into_inner) = Some(handle);
}

/// Stops forwarding (the node is going away).
pub fn uninstall() {
    *HANDLE.lock().unwrap_or_else(PoisonError::into_inner) = None;
}

/// The `tracing` layer; add it to the subscriber in `main`.
pub struct RosoutLayer;

struct Message(String);

impl Visit for Message {
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        use std::fmt::Write as _;
        if field.name() == "message" {
            let _ = write!(self.0, "{value:?}");
        } else {
            let _ = write!(self.0, " {}={value:?}", field.name());
        }
    }
    fn record_str(&mut self, field: &Field, value: &str) {
        if field.name() == "message" {
            self.0.push_str(value);
        } else {
            self.0.push_str(&format!(" {}={value}", field.name()));
        }
    }
}

impl<S: Subscriber> Layer<S> for RosoutLayer {
    fn on_event(&self, event: &Event<'_>, _ctx: Context<'_, S>) {
        let meta = event.metadata();
        if !meta.target().starts_with("densepcr") {
            return;
        }
        let level = match *meta.level() {
            Level::ERROR => LogLevel::Error,
            Level::WARN => LogLevel::Warn,
            Level::INFO => LogLevel::Info,
            _ => return,
        };
        let guard = HANDLE.lock().unwrap_or_else(PoisonError::into_inner);
        let Some(handle) = guard.as_ref() else { return };
        let mut msg = Message(String::new());
        event.record(&mut msg);
        handle.rosout_raw(
            ros2_client::builtin_interfaces::Time::now(),
            level,
            handle.base_name(),
            &msg.0,
            meta.file().unwrap_or(""),
            meta.module_path().unwrap_or(""),
            meta.line().unwrap_or(0),
        );
    }
}
