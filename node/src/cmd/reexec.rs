//! Re-executing the process with environment variables that only take effect at start-up
//! (glibc's malloc tunables), keeping its pid and arguments.

/// Re-executes this process once with `vars` set, unless `guard` is already in the environment
/// (the user chose, or this is the re-executed process). Variables the user set are kept as
/// they are. Returns only if there is nothing to do or the exec failed; the process then goes
/// on with its current environment.
pub fn with_env(guard: &str, vars: &[(&str, &str)]) {
    use std::os::unix::process::CommandExt;
    if std::env::var_os(guard).is_some() {
        return;
    }
    let Ok(exe) = std::env::current_exe() else { return };
    let mut argv = std::env::args_os();
    let mut cmd = std::process::Command::new(exe);
    if let Some(arg0) = argv.next() {
        cmd.arg0(arg0);
    }
    cmd.args(argv);
    for (k, v) in vars {
        if std::env::var_os(k).is_none() {
            cmd.env(k, v);
        }
    }
    let _ = cmd.exec();
}
