//! What the checkpoint checksum costs on a large checkpoint: a SAC learner on Pendulum-v1 with
//! a full replay buffer of one million transitions.
//!
//! `cargo test --release --test checkpoint_cost -- --ignored --nocapture` prints one JSON line:
//! the file size, the time of `save` and `restore` (which include sealing and verifying), and
//! the checksum alone (`checkpoint::verify`, one CRC32C pass over the file), median of 5.

use std::time::Instant;

use dojo::algo::{self, Algo, LearnerSpec, VecSink};
use dojo::checkpoint;
use serde_json::json;

const TRANSITIONS: u64 = 1_000_000;

fn median_ms(mut f: impl FnMut()) -> f64 {
    let mut times: Vec<f64> = (0..5)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[2]
}

#[test]
#[ignore = "a measurement: run with --ignored --nocapture"]
fn checksum_cost_on_a_sac_checkpoint_with_a_million_transitions() {
    let spec = LearnerSpec {
        algo: Algo::Sac,
        env_id: "Pendulum-v1".into(),
        env_params: Default::default(),
        // Random actions until the buffer is full: the checkpoint, not training, is measured.
        hyperparams: [
            ("buffer_size", json!(TRANSITIONS)),
            ("learning_starts", json!(TRANSITIONS)),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_owned(), v))
        .collect(),
        seed: 1,
        total_steps: TRANSITIONS,
    };
    let mut learner = algo::build(spec).expect("build");
    while learner.total_steps() < TRANSITIONS {
        learner.step(&mut VecSink::default()).expect("step");
    }
    let mut bytes = Vec::new();
    let save_ms = median_ms(|| bytes = learner.save().expect("save"));
    let restore_ms = median_ms(|| drop(algo::restore(&bytes).expect("restore")));
    let len: [u8; 8] = bytes[..8].try_into().expect("prefix");
    let header = 8..8 + u64::from_le_bytes(len) as usize;
    let checksum_ms = median_ms(|| {
        let integrity = checkpoint::verify(&bytes, header.clone()).expect("verify");
        assert_eq!(integrity, checkpoint::Integrity::Verified);
    });
    let mb = bytes.len() as f64 / 1e6;
    println!(
        "{}",
        json!({
            "checkpoint_mb": mb,
            "save_ms": save_ms,
            "restore_ms": restore_ms,
            "checksum_ms": checksum_ms,
            "checksum_ms_per_mb": checksum_ms / mb,
            "checksum_share_of_save": checksum_ms / save_ms,
            "checksum_share_of_restore": checksum_ms / restore_ms,
        })
    );
}
