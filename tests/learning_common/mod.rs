//! The exact-resume check and the training loop shared by the learning tests.
#![allow(dead_code)] // each test binary uses part of it

use dojo::algo::{self, Learner, LearnerSpec, VecSink};
use dojo::checkpoint::Checkpoint;

/// Trains a fresh learner of `spec` to its budget; the learner and the episodes it reported.
pub fn train(spec: LearnerSpec) -> (Box<dyn Learner>, VecSink) {
    let steps = spec.total_steps;
    let mut learner = algo::build(spec).expect("build");
    let mut sink = VecSink::default();
    while learner.total_steps() < steps {
        learner.step(&mut sink).expect("step");
    }
    (learner, sink)
}

/// Trains `spec` until `n` steps, saves, restores and trains until `n + m`; asserts that every
/// tensor and every piece of state equals a run of `n + m` steps straight through, and that the
/// episodes reported after the save (number, steps, return, losses) are the straight run's.
pub fn assert_resume_is_exact(spec: LearnerSpec, n: u64, m: u64) {
    let what = format!("{} on {}", spec.algo, spec.env_id);
    let mut straight = algo::build(spec.clone()).expect("build");
    let mut sink = VecSink::default();
    while straight.total_steps() < n + m {
        straight.step(&mut sink).expect("step");
    }

    let mut first = algo::build(spec).expect("build");
    while first.total_steps() < n {
        first.step(&mut VecSink::default()).expect("step");
    }
    let saved_at = first.total_steps();
    let bytes = first.save().expect("save");
    drop(first);
    let mut resumed = algo::restore(&bytes).expect("restore");
    assert_eq!(resumed.total_steps(), saved_at);
    let mut resumed_sink = VecSink::default();
    while resumed.total_steps() < n + m {
        resumed.step(&mut resumed_sink).expect("step");
    }

    let a = Checkpoint::from_bytes(&straight.save().expect("save")).expect("parse");
    let b = Checkpoint::from_bytes(&resumed.save().expect("save")).expect("parse");
    assert!(
        a == b,
        "{what}: resumed run differs from the straight run in {:?}",
        a.differences(&b)
    );
    let key =
        |e: &algo::EpisodeMetrics| (e.episode, e.total_steps, e.episode_return, e.losses.clone());
    let tail: Vec<_> = sink
        .0
        .iter()
        .filter(|e| e.total_steps > saved_at)
        .map(key)
        .collect();
    let after: Vec<_> = resumed_sink.0.iter().map(key).collect();
    assert!(
        !tail.is_empty(),
        "{what}: no episode ended after the resume"
    );
    assert_eq!(tail, after, "{what}: episodes after the resume differ");
}
