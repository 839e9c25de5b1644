//! Lines printed beside an indicatif progress bar.

use indicatif::ProgressBar;

/// Prints `msg` on stderr above `bar`. `ProgressBar::println` prints nothing while the bar is
/// hidden, as it is whenever stderr is not a terminal (a log file, `nohup`, CI), which would drop
/// warnings and validation lines from exactly the runs that are read afterwards.
pub fn say(bar: &ProgressBar, msg: impl AsRef<str>) {
    bar.suspend(|| eprintln!("{}", msg.as_ref()));
}
