//! The `spout-server` binary itself: flags and refusal of bad settings.
//! (Its presence here also makes `cargo test --workspace` build the binary
//! that the workspace's `tests/service_restart.rs` starts.)

use std::process::Command;

#[test]
fn help_lists_every_flag_with_its_env() {
    let out = Command::new(env!("CARGO_BIN_EXE_spout-server"))
        .arg("--help")
        .output()
        .expect("runs");
    assert!(out.status.success());
    let help = String::from_utf8_lossy(&out.stdout);
    for flag in [
        "--addr",
        "--db",
        "--data-dir",
        "--workers",
        "--threads-per-job",
        "--max-particles",
        "--max-duration",
        "SPOUT_DB",
        "SPOUT_WORKERS",
    ] {
        assert!(help.contains(flag), "{flag} missing from --help:\n{help}");
    }
}

#[test]
fn zero_workers_is_refused() {
    let dir = std::env::temp_dir().join(format!("spout-bin-{}", std::process::id()));
    let out = Command::new(env!("CARGO_BIN_EXE_spout-server"))
        .args(["--workers", "0", "--addr", "127.0.0.1:0"])
        .arg("--db")
        .arg(dir.join("spout.db"))
        .arg("--data-dir")
        .arg(dir.join("data"))
        .output()
        .expect("runs");
    let _ = std::fs::remove_dir_all(&dir);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--workers must be at least 1"));
}

#[test]
fn a_second_server_on_the_same_database_is_refused() {
    let dir = std::env::temp_dir().join(format!("spout-bin-lock-{}", std::process::id()));
    let start = || {
        Command::new(env!("CARGO_BIN_EXE_spout-server"))
            .args(["--addr", "127.0.0.1:0"])
            .arg("--db")
            .arg(dir.join("spout.db"))
            .arg("--data-dir")
            .arg(dir.join("data"))
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("runs")
    };
    let mut first = start();
    // Wait until the first one listens (it prints its address).
    let mut line = String::new();
    let stdout = first.stdout.take().expect("stdout");
    std::io::BufRead::read_line(&mut std::io::BufReader::new(stdout), &mut line).expect("line");
    assert!(line.contains("listening on"), "{line}");
    let second = start().wait_with_output().expect("second exits");
    let _ = first.kill();
    let _ = first.wait();
    let _ = std::fs::remove_dir_all(&dir);
    assert!(!second.status.success());
    assert!(
        String::from_utf8_lossy(&second.stderr).contains("another spout-server is using"),
        "{}",
        String::from_utf8_lossy(&second.stderr)
    );
}
