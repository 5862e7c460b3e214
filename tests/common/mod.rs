//! Helpers shared by the command-line tests: run the binary, expect success or one clear error.
#![allow(dead_code)]

use std::process::{Command, Output};

pub fn avatar(args: &[&str]) -> Output {
    avatar_on_threads(None, args)
}

/// Runs the binary, on `threads` worker threads where given (rayon's `RAYON_NUM_THREADS`).
fn avatar_on_threads(threads: Option<usize>, args: &[&str]) -> Output {
    let mut command = Command::new(env!("CARGO_BIN_EXE_avatar"));
    if let Some(n) = threads {
        command.env("RAYON_NUM_THREADS", n.to_string());
    }
    command.args(args).output().expect("the avatar binary runs")
}

pub fn ok(args: &[&str]) -> String {
    ok_on_threads(None, args)
}

/// [`ok`] on `threads` worker threads where given.
pub fn ok_on_threads(threads: Option<usize>, args: &[&str]) -> String {
    let out = avatar_on_threads(threads, args);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "avatar {args:?} failed: {stderr}");
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Runs a command that must succeed; its standard output and standard error.
pub fn ok_with_log(args: &[&str]) -> (String, String) {
    let out = avatar(args);
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "avatar {args:?} failed: {stderr}");
    (String::from_utf8_lossy(&out.stdout).into_owned(), stderr)
}

/// Runs a command that must fail on bad input: exit code 2, one `error:` line naming `name`, no panic.
pub fn fails(args: &[&str], name: &str) -> String {
    let out = avatar(args);
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(
        out.status.code(),
        Some(avatar::error::EXIT_BAD_INPUT),
        "avatar {args:?}: {stderr}"
    );
    assert!(stderr.starts_with("error: "), "{stderr}");
    assert_eq!(stderr.trim_end().lines().count(), 1, "{stderr}");
    assert!(stderr.contains(name), "error should name {name}: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    stderr
}

pub mod detector;
pub mod gltf;
pub mod shapes;
pub mod tracking;
