//! Campaign shards on an existing engine: seed-range shards of `dynland-tools campaign` run
//! through GNU parallel, merged with `campaign merge`, give the single run's summary; merging
//! shards that overlap or come from another campaign is refused, and a gap is reported.
// Test helpers outside #[test] functions panic on purpose too.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const BIN: &str = env!("CARGO_BIN_EXE_dynland-tools");

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn run(cmd: &mut Command) -> Output {
    cmd.current_dir(root()).output().expect("spawn")
}

fn ok(cmd: &mut Command) -> String {
    let out = run(cmd);
    assert!(
        out.status.success(),
        "{cmd:?} failed: {}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8")
}

/// The summary JSON (the last stdout line) without the wall-clock figures, which differ from
/// run to run.
fn summary_without_wall(stdout: &str) -> serde_json::Value {
    let line = stdout.lines().last().expect("a summary line");
    let mut v: serde_json::Value = serde_json::from_str(line).expect("summary JSON");
    let m = v.as_object_mut().expect("object");
    assert!(m.remove("wall_s").is_some() && m.remove("realtime_factor").is_some());
    v
}

/// (seed, setpoint hash, config id) of every line of a JSON-line file.
fn runs(path: &Path) -> Vec<(u64, String, String)> {
    std::fs::read_to_string(path)
        .expect("read")
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).expect("line");
            (
                v["seed"].as_u64().expect("seed"),
                v["setpoint_hash"].as_str().expect("hash").to_string(),
                v["config_id"].as_str().expect("config id").to_string(),
            )
        })
        .collect()
}

/// Given four seeds of the moving scenario, when they run as two seed-range shards through GNU
/// parallel (one thread each) and as one campaign, then `campaign merge` of the shards prints
/// the single campaign's summary (wall-clock figures aside) and every seed flew the same
/// setpoints under the same config id; merging overlapping shards or another campaign's shard
/// fails naming the seed or the files, and a missing seed range is warned about.
#[test]
fn gnu_parallel_shards_merge_to_the_single_campaign() {
    let have_parallel = Command::new("parallel")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    assert!(
        have_parallel,
        "GNU parallel is not on PATH: `cargo xtask deps` installs it (Debian package `parallel`)"
    );
    let dir = std::env::temp_dir().join(format!("dynland-shards-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    let d = dir.display().to_string();

    // When: the shards through GNU parallel ({} = the seed range, {#} = the job number).
    ok(Command::new("parallel").args([
        "--will-cite",
        "--halt",
        "now,fail=1",
        "-j",
        "2",
        BIN,
        "campaign",
        "--scenario",
        "moving",
        "--seeds",
        "{}",
        "--threads",
        "1",
        "--out",
        &format!("{d}/shard-{{#}}.jsonl"),
        ":::",
        "0..2",
        "2..4",
    ]));
    let (s1, s2) = (dir.join("shard-1.jsonl"), dir.join("shard-2.jsonl"));
    let single = dir.join("single.jsonl");
    let single_out = ok(Command::new(BIN).args([
        "campaign",
        "--scenario",
        "moving",
        "--seeds",
        "0..4",
        "--threads",
        "2",
        "--json",
        "--out",
        &single.display().to_string(),
    ]));
    let merged_out = ok(Command::new(BIN).args([
        "campaign",
        "merge",
        "--json",
        &s1.display().to_string(),
        &s2.display().to_string(),
    ]));

    // Then: the same summary, the same flights.
    let (a, b) = (
        summary_without_wall(&single_out),
        summary_without_wall(&merged_out),
    );
    assert_eq!(a, b, "merged shards vs the single campaign");
    assert_eq!(a["runs"], 4);
    let mut sharded = runs(&s1);
    sharded.extend(runs(&s2));
    sharded.sort();
    let mut whole = runs(&single);
    whole.sort();
    assert_eq!(sharded, whole, "per-seed setpoint hashes and config ids");
    assert!(whole
        .iter()
        .all(|(_, _, id)| id == &whole[0].2 && id.len() == 16));

    // Overlapping shards: refused, naming the seed and both files.
    let out = run(Command::new(BIN).args([
        "campaign",
        "merge",
        &single.display().to_string(),
        &s1.display().to_string(),
    ]));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "overlap accepted");
    assert!(
        err.contains("seed 0 is in") && err.contains("single.jsonl") && err.contains("shard-1"),
        "{err}"
    );

    // Another campaign (the paper's standard controller): refused, naming it.
    let other = dir.join("standard.jsonl");
    ok(Command::new(BIN).args([
        "campaign",
        "--scenario",
        "moving",
        "--seeds",
        "4..5",
        "--controller",
        "standard",
        "--threads",
        "1",
        "--out",
        &other.display().to_string(),
    ]));
    let out = run(Command::new(BIN).args([
        "campaign",
        "merge",
        &s1.display().to_string(),
        &other.display().to_string(),
    ]));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "a mixed merge accepted");
    assert!(
        err.contains("is not the campaign of") && err.contains("standard.jsonl"),
        "{err}"
    );

    // A gap (seed 2 in no file): merged, with a warning naming the range.
    let last = dir.join("seed-3.jsonl");
    let line3 = std::fs::read_to_string(&s2)
        .expect("read")
        .lines()
        .find(|l| l.contains("\"seed\":3,"))
        .expect("seed 3")
        .to_string();
    std::fs::write(&last, line3 + "\n").expect("write");
    let out = run(Command::new(BIN).args([
        "campaign",
        "merge",
        "--json",
        &s1.display().to_string(),
        &last.display().to_string(),
    ]));
    assert!(out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("seeds 2..3 are in no file"), "{err}");
    assert_eq!(
        summary_without_wall(&String::from_utf8_lossy(&out.stdout))["runs"],
        3
    );
    let _ = std::fs::remove_dir_all(&dir);
}
