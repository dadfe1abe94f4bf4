//! Behaviour kept: the in-process campaign flies the recorded flights. The setpoint hash of a run
//! covers every SET_ATTITUDE_TARGET the app sent (time, quaternion, thrust), so one changed
//! setpoint changes it. A deliberate change of the flights re-measures the list (its header says
//! on which commit); a refactor must keep it.
// Test helpers outside #[test] functions panic on purpose too.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use dynland_tools::campaign::{load_options, run_seeds};
use std::collections::BTreeMap;
use std::path::Path;

/// `scenario -> [(seed, hash)]` from the recorded list.
fn golden() -> BTreeMap<String, Vec<(u64, String)>> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/setpoint_hashes.txt");
    let text = std::fs::read_to_string(&path).expect("the hash list");
    let mut out: BTreeMap<String, Vec<(u64, String)>> = BTreeMap::new();
    for line in text
        .lines()
        .filter(|l| !l.starts_with('#') && !l.is_empty())
    {
        let cols: Vec<&str> = line.split_whitespace().collect();
        assert_eq!(cols.len(), 3, "line `{line}`");
        out.entry(cols[0].to_string())
            .or_default()
            .push((cols[1].parse().expect("seed"), cols[2].to_string()));
    }
    out
}

/// Given the recorded hashes of the moving, static and truck scenarios, seeds 0..50, when the
/// same seeds are flown now with the params file each scenario picks, then every run's setpoint
/// hash is the same.
#[test]
fn the_campaign_flies_the_recorded_flights() {
    // Run from the workspace root: the params and scenario paths are relative to it.
    std::env::set_current_dir(Path::new(env!("CARGO_MANIFEST_DIR")).join("..")).expect("cd");
    let golden = golden();
    assert_eq!(golden.len(), 3, "three scenarios");
    let bar = indicatif::ProgressBar::hidden();
    let mut differ = vec![];
    for (scenario, runs) in &golden {
        assert_eq!(runs.len(), 50, "{scenario}");
        let params = dynland_tools::demo::default_params_for(scenario);
        let opts = load_options(&params, scenario, None).expect("options");
        let results = run_seeds(&opts, 0..50, &bar, &|_| {});
        for ((seed, want), r) in runs.iter().zip(&results) {
            assert_eq!(*seed, r.seed);
            if *want != r.setpoint_hash {
                differ.push(format!(
                    "{scenario} seed {seed}: {} (was {want}), {}",
                    r.setpoint_hash, r.outcome
                ));
            }
        }
    }
    assert!(
        differ.is_empty(),
        "{} runs differ:\n{}",
        differ.len(),
        differ.join("\n")
    );
}
