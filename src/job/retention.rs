//! Which of a job's checkpoints are kept (`JobSpec::keep_checkpoints`), and what
//! ListCheckpoints says of each.
//!
//! What exists is what is on disk ([`Store::checkpoints`]): a checkpoint is a file written
//! atomically, named by its step, so a crash between writing one and recording its event
//! leaves a complete file that is listed and restored. What is known of a file beyond its
//! step, size and time is the evaluation recorded at its step, if any. "Best" is the
//! checkpoint at the step of the job's best evaluation (the first of the highest mean): with
//! retention on, the runner checkpoints at every new best before recording its evaluation, so
//! the best evaluation always has its checkpoint.

use super::{JobError, ScoredStep, Store, store::CheckpointFile};

/// What checkpoints a job keeps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Retention {
    /// The latest this many plus the best; 0: only the latest, without a best (the behaviour
    /// of dojo before retention, one checkpoint a job).
    pub keep: u32,
}

impl Retention {
    /// How many of the latest checkpoints are kept.
    pub fn latest(self) -> usize {
        self.keep.max(1) as usize
    }

    /// Whether the checkpoint of the best evaluation is kept beside the latest ones (and
    /// written at each new best).
    pub fn keeps_best(self) -> bool {
        self.keep > 0
    }
}

/// A kept checkpoint, as ListCheckpoints shows it.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckpointInfo {
    /// The environment step it holds.
    pub step: u64,
    /// When it was written, ms since the Unix epoch (0: unknown).
    pub written_ms: i64,
    /// File size.
    pub bytes: u64,
    /// Whether it is the latest (a restart resumes from it).
    pub latest: bool,
    /// Whether it holds the policy of the job's best evaluation.
    pub best: bool,
    /// Mean return of the evaluation recorded at its step, if one was.
    pub eval_mean: Option<f64>,
    /// The file.
    pub path: std::path::PathBuf,
}

/// Which of a job's checkpoints (for a later `init_from`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CheckpointChoice {
    /// The latest.
    Latest,
    /// The one of the best evaluation.
    Best,
    /// The one at this step.
    Step(u64),
}

/// The best of `evaluations`: the first with the highest mean, as the best policy is chosen
/// (a later equal mean does not replace it).
pub fn best(evaluations: &[ScoredStep]) -> Option<ScoredStep> {
    let mut best: Option<ScoredStep> = None;
    for e in evaluations {
        if best.is_none_or(|b| e.mean > b.mean) {
            best = Some(*e);
        }
    }
    best
}

/// Describes `files` (oldest first) with the recorded `evaluations`.
pub fn describe(files: &[CheckpointFile], evaluations: &[ScoredStep]) -> Vec<CheckpointInfo> {
    let best = best(evaluations).map(|b| b.step);
    let latest = files.last().map(|f| f.step);
    files
        .iter()
        .map(|f| CheckpointInfo {
            step: f.step,
            written_ms: f.written_ms,
            bytes: f.bytes,
            latest: Some(f.step) == latest,
            best: Some(f.step) == best,
            // The last evaluation at the step: one redone after a restart repeats the first.
            eval_mean: evaluations
                .iter()
                .rev()
                .find(|e| e.step == f.step)
                .map(|e| e.mean),
            path: f.path.clone(),
        })
        .collect()
}

/// The checkpoint `choice` picks among `kept` (as [`describe`] gives them).
pub fn choose(kept: &[CheckpointInfo], choice: CheckpointChoice) -> Option<&CheckpointInfo> {
    match choice {
        CheckpointChoice::Latest => kept.iter().find(|c| c.latest),
        CheckpointChoice::Best => kept.iter().find(|c| c.best),
        CheckpointChoice::Step(step) => kept.iter().find(|c| c.step == step),
    }
}

/// Which of `steps` (ascending) `retention` deletes when the best evaluation is at `best`:
/// all but the latest ones and, when retention keeps it, the best.
pub fn doomed(steps: &[u64], retention: Retention, best: Option<u64>) -> Vec<u64> {
    let first_latest = steps.len().saturating_sub(retention.latest());
    steps[..first_latest]
        .iter()
        .copied()
        .filter(|&s| !(retention.keeps_best() && Some(s) == best))
        .collect()
}

/// Deletes job `id`'s checkpoints that `retention` does not keep. Called only once the newest
/// checkpoint is durable (written, fsynced and renamed), so a crash at any point leaves the
/// latest one loadable.
pub fn prune(
    store: &Store,
    id: u64,
    retention: Retention,
    best: Option<u64>,
) -> Result<(), JobError> {
    let files = store.checkpoints(id, 0)?;
    let steps: Vec<u64> = files.iter().map(|f| f.step).collect();
    let doomed = doomed(&steps, retention, best);
    for file in files.iter().filter(|f| doomed.contains(&f.step)) {
        store.remove_checkpoint(file)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scored(pairs: &[(u64, f64)]) -> Vec<ScoredStep> {
        pairs
            .iter()
            .map(|&(step, mean)| ScoredStep { step, mean })
            .collect()
    }

    #[test]
    fn retention_keeps_the_latest_n_and_the_best() {
        let steps = [1000, 2000, 3000, 4000, 5000];
        let keep = |n| Retention { keep: n };
        assert_eq!(doomed(&steps, keep(2), Some(2000)), [1000, 3000]);
        // The best among the latest costs nothing extra.
        assert_eq!(doomed(&steps, keep(2), Some(5000)), [1000, 2000, 3000]);
        assert_eq!(doomed(&steps, keep(2), None), [1000, 2000, 3000]);
        assert_eq!(doomed(&steps, keep(10), Some(1000)), Vec::<u64>::new());
        // 0, the default: the latest only, as before retention.
        assert_eq!(
            doomed(&steps, keep(0), Some(2000)),
            [1000, 2000, 3000, 4000]
        );
        assert_eq!(doomed(&[], keep(0), None), Vec::<u64>::new());
    }

    #[test]
    fn the_best_is_the_first_of_the_highest_evaluation_mean() {
        let evals = scored(&[
            (1000, -300.0),
            (2000, -150.0),
            (3000, -150.0),
            (4000, -200.0),
        ]);
        assert_eq!(best(&evals).map(|b| b.step), Some(2000));
        assert_eq!(best(&[]), None);
    }

    #[test]
    fn listing_marks_the_latest_and_the_best_and_gives_each_its_evaluation() {
        let file = |step| CheckpointFile {
            step,
            path: format!("step-{step}").into(),
            bytes: step * 10,
            written_ms: step as i64,
        };
        let files = [file(2000), file(2500), file(3000)];
        let evals = scored(&[(1000, -300.0), (2000, -150.0), (3000, -200.0)]);
        let kept = describe(&files, &evals);
        let flags: Vec<_> = kept
            .iter()
            .map(|c| (c.step, c.latest, c.best, c.eval_mean))
            .collect();
        assert_eq!(
            flags,
            [
                (2000, false, true, Some(-150.0)),
                (2500, false, false, None),
                (3000, true, false, Some(-200.0)),
            ]
        );
        let step = |c: Option<&CheckpointInfo>| c.map(|c| c.step);
        assert_eq!(step(choose(&kept, CheckpointChoice::Latest)), Some(3000));
        assert_eq!(step(choose(&kept, CheckpointChoice::Best)), Some(2000));
        assert_eq!(
            step(choose(&kept, CheckpointChoice::Step(2500))),
            Some(2500)
        );
        assert_eq!(step(choose(&kept, CheckpointChoice::Step(1000))), None);
    }
}
