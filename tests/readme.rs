//! The README's command blocks, run as written: a newcomer's first two commands must work.

use crate::common;

use std::time::Duration;

/// The ```sh blocks of README.md, each as its lines.
fn blocks() -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(common::repo().join("README.md")).unwrap();
    let mut blocks = Vec::new();
    let mut current: Option<Vec<String>> = None;
    for line in text.lines() {
        match (&mut current, line.trim()) {
            (None, "```sh") => current = Some(Vec::new()),
            (Some(_), "```") => blocks.push(current.take().unwrap()),
            (Some(b), l) => b.push(l.to_string()),
            _ => {}
        }
    }
    blocks
}

/// The two set-up commands: the main job and the tests. The test command is the one running
/// this test; the main job runs here as written, after the build it begins with (done: the
/// tests run on the release build).
#[test]
fn the_readmes_two_commands_are_the_main_job_and_the_tests_and_the_main_job_runs() {
    let blocks = blocks();
    let build = "cargo build --release --workspace";
    assert_eq!(
        blocks,
        [
            vec![format!("{build} && ./target/release/isochronctl demo")],
            vec![format!("{build} && cargo test --release --workspace --all-targets")]
        ],
        "README.md's command blocks changed: run each here"
    );
    let ci = std::fs::read_to_string(common::repo().join(".ci/run")).unwrap();
    assert!(ci.contains(&blocks[1][0]), ".ci/run runs the README's test command");
    let dir = tempfile::tempdir().unwrap();
    // As written, in the repository root (the demo runs in a namespace of its own); only its
    // outputs go elsewhere than its default `out/demo`.
    let demo = blocks[0][0].split(" && ").nth(1).unwrap();
    let mut words = demo.split_whitespace();
    let program = common::repo().join(words.next().unwrap());
    let mut child = common::Child(
        std::process::Command::new(program)
            .args(words)
            .args(["--out"])
            .arg(dir.path())
            .current_dir(common::repo())
            .env("RUST_LOG", "warn")
            .stdout(std::process::Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let mut text = String::new();
    std::io::Read::read_to_string(child.0.stdout.as_mut().unwrap(), &mut text).unwrap();
    let status = common::wait_exit(&mut child, Duration::from_secs(30));
    assert!(status.success(), "{text}");
    for line in ["tempo: period", "replay through the same controller"] {
        assert!(text.contains(line), "the summary has no '{line}':\n{text}");
    }
}
