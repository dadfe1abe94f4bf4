//! Fuzzing on stable Rust, bounded: property tests (proptest, a fixed case count and seed, no
//! persistence files) of the two parsers that take bytes from outside: the MAVLink datagram
//! parser and stream reassembler (`dynland::node::link`, `dynland::app::transport`) and the
//! params loader (`Params::from_toml_str`). They run with the test suite (`cargo test --test
//! fuzz`, in `cargo xtask test` and so in CI) in a few seconds: no panic, counters consistent.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use dynland::app::transport::StreamReassembler;
use dynland::node::link::{self, LinkCounters};
use dynland::params::Params;
use mavlink::dialects::common::MavMessage;
use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
use std::cell::Cell;

/// Cases per property: enough to find the shallow bugs, small enough for every test run.
const CASES: u32 = 2_000;
/// The seed of every property (a failure is reproduced by running the test again).
const SEED: [u8; 32] = *b"dynland issue 16 fuzz seed 00001";

fn runner() -> TestRunner {
    let config = Config {
        cases: CASES,
        failure_persistence: None,
        ..Config::default()
    };
    TestRunner::new_with_rng(config, TestRng::from_seed(RngAlgorithm::ChaCha, &SEED))
}

/// Valid frames of a few kinds (heartbeat, setpoint, command), as the app sends them.
fn frames() -> Vec<Vec<u8>> {
    let msgs = [
        link::heartbeat(),
        link::attitude_target(1234, 1, [1.0, 0.0, 0.0, 0.0], 0.5),
        link::arm_disarm(1, true, false, 0),
        link::set_px4_mode(1, 6, 0, 0),
    ];
    msgs.iter()
        .enumerate()
        .map(|(i, m)| {
            let mut b = vec![];
            link::encode(&mut b, 1, i as u8, m).unwrap();
            b
        })
        .collect()
}

/// A datagram: valid frames, garbage, truncations and byte flips mixed.
fn datagram() -> impl Strategy<Value = Vec<u8>> {
    let pieces = prop::collection::vec(
        prop_oneof![
            (0usize..4).prop_map(|i| frames()[i].clone()),
            prop::collection::vec(any::<u8>(), 0..64),
            (0usize..4, 1usize..40).prop_map(|(i, cut)| {
                let f = &frames()[i];
                f[..f.len().saturating_sub(cut)].to_vec()
            }),
            (0usize..4, any::<prop::sample::Index>(), any::<u8>()).prop_map(|(i, at, x)| {
                let mut f = frames()[i].clone();
                let k = at.index(f.len());
                f[k] ^= x | 1;
                f
            }),
            Just(vec![0xFD]),
            Just(vec![0xFE]),
        ],
        0..8,
    );
    pieces.prop_map(|p| p.concat())
}

#[test]
fn fuzz_datagram_parser_never_panics_and_counts_consistently() {
    let (with_messages, garbage) = (Cell::new(0u32), Cell::new(0u32));
    runner()
        .run(&datagram(), |bytes| {
            let mut counters = LinkCounters::default();
            let mut out: Vec<(mavlink::MavHeader, MavMessage)> = vec![];
            link::parse_datagram(&bytes, &mut out, &mut counters);
            // One datagram counted; every message counted once; garbage iff no message.
            prop_assert_eq!(counters.datagrams, 1);
            prop_assert_eq!(counters.messages, out.len() as u64);
            prop_assert_eq!(counters.garbage_datagrams, u64::from(out.is_empty()));
            prop_assert!(out.len() <= bytes.len() / 12);
            if out.is_empty() {
                garbage.set(garbage.get() + 1);
            } else {
                with_messages.set(with_messages.get() + 1);
            }
            Ok(())
        })
        .unwrap();
    // The cases are not degenerate: both kinds were tried, many times.
    assert!(
        with_messages.get() > 200 && garbage.get() > 200,
        "{} with messages, {} garbage",
        with_messages.get(),
        garbage.get()
    );
}

#[test]
fn fuzz_stream_reassembler_never_panics_and_recovers_every_intact_frame() {
    // A stream of intact frames and magic-free garbage, cut into arbitrary reads.
    let garbage = prop::collection::vec(
        any::<u8>().prop_filter("no magic", |b| *b != 0xFD && *b != 0xFE),
        0..30,
    );
    let stream = prop::collection::vec((0usize..4, garbage), 1..10);
    let cuts = prop::collection::vec(1usize..64, 1..40);
    runner()
        .run(&(stream, cuts), |(stream, cuts)| {
            let all = frames();
            let mut bytes = vec![];
            for (i, g) in &stream {
                bytes.extend_from_slice(g);
                bytes.extend_from_slice(&all[*i]);
            }
            let mut r = StreamReassembler::new();
            let mut counters = LinkCounters::default();
            let mut out = vec![];
            let mut at = 0;
            let mut reads = 0u64;
            for c in cuts.iter().cycle() {
                if at >= bytes.len() {
                    break;
                }
                let end = (at + c).min(bytes.len());
                r.push(&bytes[at..end], &mut out, &mut counters);
                reads += 1;
                at = end;
                prop_assert!(r.buffered() < mavlink::consts::MAX_FRAME_SIZE);
            }
            // Every intact frame comes out once, in order; counters agree.
            prop_assert_eq!(out.len(), stream.len());
            prop_assert_eq!(counters.messages, out.len() as u64);
            prop_assert_eq!(counters.datagrams, reads);
            prop_assert_eq!(r.buffered(), 0);
            let garbage: usize = stream.iter().map(|(_, g)| g.len()).sum();
            prop_assert_eq!(r.discarded_bytes(), garbage as u64);
            Ok(())
        })
        .unwrap();
}

#[test]
fn fuzz_stream_reassembler_with_corrupt_bytes_never_panics() {
    let chunks = prop::collection::vec(datagram(), 1..12);
    runner()
        .run(&chunks, |chunks| {
            let mut r = StreamReassembler::new();
            let mut counters = LinkCounters::default();
            let mut out = vec![];
            for c in &chunks {
                let before = out.len();
                let garbage_before = counters.garbage_datagrams;
                r.push(c, &mut out, &mut counters);
                prop_assert!(r.buffered() < mavlink::consts::MAX_FRAME_SIZE);
                // A read counted as garbage yielded nothing.
                if counters.garbage_datagrams > garbage_before {
                    prop_assert_eq!(out.len(), before);
                }
            }
            prop_assert_eq!(counters.datagrams, chunks.len() as u64);
            prop_assert_eq!(counters.messages, out.len() as u64);
            Ok(())
        })
        .unwrap();
}

/// The default params file with one line changed: its value replaced by a random token,
/// the line dropped, or a random line added.
fn mutated_params() -> impl Strategy<Value = String> {
    let text = Params::default_file_text().to_string();
    let n = text.lines().count();
    let token = prop_oneof![
        Just("-1.0".to_string()),
        Just("0".to_string()),
        Just("1e309".to_string()),
        Just("nan".to_string()),
        Just("\"\"".to_string()),
        Just("[]".to_string()),
        Just("true".to_string()),
        Just("\"udpin:999.0.0.1:1\"".to_string()),
        any::<i64>().prop_map(|i| i.to_string()),
        any::<f64>().prop_map(|f| format!("{f:?}")),
        "[ -~]{0,12}".prop_map(|s| s.to_string()),
    ];
    (0..n, 0u8..3, token).prop_map(move |(k, how, tok)| {
        let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
        match how {
            0 => {
                if let Some((key, _)) = lines[k].split_once('=') {
                    lines[k] = format!("{key}= {tok}");
                }
            }
            1 => {
                lines.remove(k);
            }
            _ => lines.insert(k, tok),
        }
        lines.join("\n")
    })
}

#[test]
fn fuzz_params_loader_never_panics_and_what_it_accepts_is_valid() {
    let file = "fuzz.toml";
    let (accepted, refused) = (Cell::new(0u32), Cell::new(0u32));
    runner()
        .run(&mutated_params(), |text| {
            match Params::from_toml_str(&text, file) {
                Ok(p) => {
                    accepted.set(accepted.get() + 1);
                    prop_assert!(p.validate().is_ok());
                }
                // Every error names the file.
                Err(e) => {
                    refused.set(refused.get() + 1);
                    prop_assert!(e.to_string().contains(file), "{}", e);
                }
            }
            Ok(())
        })
        .unwrap();
    assert!(
        accepted.get() > 50 && refused.get() > 500,
        "{} accepted, {} refused",
        accepted.get(),
        refused.get()
    );
}

#[test]
fn fuzz_params_loader_on_arbitrary_text_never_panics() {
    runner()
        .run(&"(?s).{0,200}", |text| {
            let _ = Params::from_toml_str(&text, "fuzz.toml");
            Ok(())
        })
        .unwrap();
}
