//! What a benchmark run writes: the markdown table, the curves and runs as CSV, the plot, and
//! the lines printed as runs finish.

use std::fmt::Write as _;
use std::path::Path;

use super::ZooError;
use super::cells::{RunPlan, Solved, ZooCell};
use super::run::RunResult;

/// A run and how it ended.
#[derive(Debug, Clone)]
pub struct Finished {
    /// What was run.
    pub plan: RunPlan,
    /// Its result, or why it has none.
    pub outcome: Result<RunResult, String>,
}

/// Where and how the runs were made, for the header.
#[derive(Debug, Clone)]
pub struct Provenance {
    /// The command line.
    pub command: String,
    /// CPU model (`/proc/cpuinfo`).
    pub cpu: String,
    /// Cores this process may use.
    pub cores: usize,
    /// dojo's commit (`git rev-parse`), or its crate version outside a checkout.
    pub dojo: String,
    /// When, UTC.
    pub date: String,
    /// Where the runs ran.
    pub runner: String,
    /// Whether budgets were `--quick`'s.
    pub quick: bool,
    /// The data directory as given, for the notes.
    pub data_dir: String,
}

impl Provenance {
    /// Reads the machine, the commit and the clock.
    pub fn detect(command: String, runner: String, quick: bool, data_dir: String) -> Provenance {
        let cpu = std::fs::read_to_string("/proc/cpuinfo")
            .ok()
            .and_then(|s| {
                s.lines()
                    .find(|l| l.starts_with("model name"))
                    .and_then(|l| l.split_once(':'))
                    .map(|(_, m)| m.trim().to_owned())
            })
            .unwrap_or_else(|| "unknown CPU".to_owned());
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let git = |args: &[&str]| {
            std::process::Command::new("git")
                .args(args)
                .output()
                .ok()
                .filter(|o| o.status.success())
                .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_owned())
        };
        let version = env!("CARGO_PKG_VERSION");
        let dojo = match git(&["rev-parse", "--short=12", "HEAD"]) {
            Some(commit) if !commit.is_empty() => {
                let dirty = git(&["status", "--porcelain", "--untracked-files=no"])
                    .is_some_and(|s| !s.is_empty());
                format!(
                    "{version}, commit {commit}{}",
                    if dirty { "-dirty" } else { "" }
                )
            }
            _ => format!("{version} (no git checkout here)"),
        };
        Provenance {
            command,
            cpu,
            cores,
            dojo,
            date: utc_now(),
            runner,
            quick,
            data_dir,
        }
    }
}

/// `YYYY-MM-DD HH:MM UTC` from the system clock (civil-from-days, H. Hinnant's algorithm).
fn utc_now() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let (days, rem) = ((secs / 86_400) as i64, secs % 86_400);
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02} {:02}:{:02} UTC",
        rem / 3600,
        rem % 3600 / 60
    )
}

/// A cell's figures over its finished seeds.
#[derive(Debug, Clone)]
pub struct CellSummary {
    /// The cell.
    pub cell: &'static ZooCell,
    /// Seeds with a result, in seed order, with it.
    pub runs: Vec<(u64, RunResult)>,
    /// Seeds that failed.
    pub failed: usize,
    /// The budget the runs trained for (the zoo's, or `--quick`'s).
    pub budget: u64,
}

impl CellSummary {
    /// Gathers `cell`'s runs from `finished`.
    pub fn of(cell: &'static ZooCell, finished: &[Finished]) -> CellSummary {
        let mine = || finished.iter().filter(|f| std::ptr::eq(f.plan.cell, cell));
        let mut runs: Vec<_> = mine()
            .filter_map(|f| Some((f.plan.seed, f.outcome.as_ref().ok()?.clone())))
            .collect();
        runs.sort_by_key(|(seed, _)| *seed);
        let failed = mine().filter(|f| f.outcome.is_err()).count();
        let budget = mine().next().map_or(cell.budget, |f| f.plan.budget);
        CellSummary {
            cell,
            runs,
            failed,
            budget,
        }
    }

    /// Mean and standard deviation (over seeds, population) of the final evaluation means.
    pub fn final_mean_std(&self) -> Option<(f64, f64)> {
        mean_std(self.runs.iter().map(|(_, r)| r.final_eval.mean_return))
    }

    /// Mean final success rate over seeds (goal environments).
    pub fn final_success(&self) -> Option<f64> {
        let rates: Option<Vec<f64>> = self
            .runs
            .iter()
            .map(|(_, r)| r.final_eval.success_rate)
            .collect();
        mean_std(rates?.into_iter()).map(|(m, _)| m)
    }

    /// The median over seeds of the first evaluation step at the threshold (a seed that
    /// never reaches it counts as never), and how many seeds reached it.
    pub fn solved_at(&self) -> (Option<f64>, usize) {
        let mut steps: Vec<f64> = self
            .runs
            .iter()
            .map(|(_, r)| {
                solved_step(self.cell.solved_threshold, r).map_or(f64::INFINITY, |s| s as f64)
            })
            .collect();
        let reached = steps.iter().filter(|s| s.is_finite()).count();
        steps.sort_by(f64::total_cmp);
        let n = steps.len();
        let median = match n {
            0 => f64::INFINITY,
            _ if n % 2 == 1 => steps[n / 2],
            _ => (steps[n / 2 - 1] + steps[n / 2]) / 2.0,
        };
        (median.is_finite().then_some(median), reached)
    }

    /// Mean over seeds of each run's wall seconds and steps per second.
    pub fn speed(&self) -> Option<(f64, f64)> {
        let wall = mean_std(self.runs.iter().map(|(_, r)| r.wall_s))?.0;
        let sps = mean_std(self.runs.iter().map(|(_, r)| r.steps_per_sec()))?.0;
        Some((wall, sps))
    }

    /// How the cell compares with the zoo's figure.
    pub fn verdict(&self) -> &'static str {
        match (self.final_mean_std(), self.cell.zoo_mean, self.cell.zoo_std) {
            (Some((m, _)), Some(zoo), _) if m >= zoo => "yes",
            (Some((m, _)), Some(zoo), Some(std)) if m >= zoo - std => "no, within the zoo's std",
            (Some(_), Some(_), _) => "no",
            _ => "-",
        }
    }

    /// The cell's row of the markdown table.
    pub fn row(&self) -> String {
        let c = self.cell;
        let zoo = match (c.zoo_mean, c.zoo_std) {
            (Some(m), Some(s)) => format!("{m:.1} ± {s:.1}"),
            _ => "none published".to_owned(),
        };
        let success = |r: Option<f64>| r.map_or(String::new(), |r| format!(", success {r:.2}"));
        let dojo = match self.final_mean_std() {
            Some((m, s)) => format!("{m:.1} ± {s:.1}{}", success(self.final_success())),
            None => "no result".to_owned(),
        };
        let mut seeds: Vec<String> = self
            .runs
            .iter()
            .map(|(seed, r)| {
                let e = &r.final_eval;
                format!("{seed}: {:.1}{}", e.mean_return, success(e.success_rate))
            })
            .collect();
        if self.failed > 0 {
            seeds.push(format!("{} failed", self.failed));
        }
        let (median, reached) = self.solved_at();
        let solved = match median {
            Some(s) => format!(
                "{} ({reached}/{})",
                thousands(s.round() as u64),
                self.runs.len()
            ),
            None => format!("not reached ({reached}/{})", self.runs.len()),
        };
        let (wall, sps) = self
            .speed()
            .map_or(("-".to_owned(), "-".to_owned()), |(w, s)| {
                (format!("{w:.1}"), format!("{s:.0}"))
            });
        format!(
            "| {} | {} | {} | {zoo} | {dojo} | {} | {solved} | {wall} | {sps} | {} |",
            c.env,
            c.algo,
            thousands(self.budget),
            seeds.join("; "),
            self.verdict()
        )
    }
}

/// The header of the markdown table.
pub const TABLE_HEADER: &str = "| env | algo | budget | zoo | dojo (mean ± std over seeds) | \
    seeds | solved at (median) | wall s | steps/s | at or above zoo |\n\
    | --- | --- | ---: | ---: | ---: | --- | ---: | ---: | ---: | --- |";

fn mean_std(xs: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    let xs: Vec<f64> = xs.collect();
    if xs.is_empty() {
        return None;
    }
    let n = xs.len() as f64;
    let mean = xs.iter().sum::<f64>() / n;
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
    Some((mean, var.sqrt()))
}

/// The first periodic evaluation step at the threshold.
pub fn solved_step(solved: Solved, run: &RunResult) -> Option<u64> {
    run.curve
        .iter()
        .find(|p| solved.reached(p.mean, p.success_rate))
        .map(|p| p.step)
}

/// `1234567` as `1,234,567`.
pub(super) fn thousands(n: u64) -> String {
    let digits = n.to_string();
    let mut out = String::new();
    for (i, ch) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(ch);
    }
    out
}

/// The line printed when a run ends.
pub fn run_line(f: &Finished) -> String {
    let (c, seed) = (f.plan.cell, f.plan.seed);
    match &f.outcome {
        Ok(r) => {
            let e = &r.final_eval;
            let success = e
                .success_rate
                .map_or(String::new(), |s| format!(", success {s:.2}"));
            let solved = solved_step(c.solved_threshold, r).map_or("not reached".to_owned(), |s| {
                format!("solved at {}", thousands(s))
            });
            format!(
                "{} {} seed {seed}: final {:.2} ± {:.2}{success} after {} steps in {:.1} s \
                 ({:.0} steps/s); {solved}",
                c.env,
                c.algo,
                e.mean_return,
                e.std_return,
                r.steps,
                r.wall_s,
                r.steps_per_sec()
            )
        }
        Err(reason) => format!("{} {} seed {seed}: FAILED: {reason}", c.env, c.algo),
    }
}

/// The whole markdown file.
pub fn markdown(p: &Provenance, cells: &[&'static ZooCell], finished: &[Finished]) -> String {
    let mut md = String::new();
    let _ = writeln!(md, "# dojo against rl-baselines3-zoo\n");
    let _ = writeln!(
        md,
        "Generated by `{}` on {} ({} cores), dojo {}, {}. {}.\n",
        p.command, p.cpu, p.cores, p.dojo, p.date, p.runner
    );
    if p.quick {
        let _ = writeln!(
            md,
            "**`--quick`**: tiny budgets that only check the benchmark runs; the figures say \
             nothing about learning.\n"
        );
    }
    let _ = writeln!(md, "{TABLE_HEADER}");
    for cell in cells {
        let _ = writeln!(md, "{}", CellSummary::of(cell, finished).row());
    }
    // The environments by cadence, as run (`--quick` has its own).
    let mut by_cadence: Vec<(u64, Vec<&str>)> = Vec::new();
    for f in finished {
        let (every, env) = (f.plan.eval_every, f.plan.cell.env);
        match by_cadence.iter_mut().find(|(e, _)| *e == every) {
            Some((_, envs)) if envs.contains(&env) => {}
            Some((_, envs)) => envs.push(env),
            None => by_cadence.push((every, vec![env])),
        }
    }
    let cadence: Vec<String> = by_cadence
        .iter()
        .map(|(every, envs)| format!("{} env steps on {}", thousands(*every), envs.join(", ")))
        .collect();
    let (eval_n, final_n) = finished
        .first()
        .map_or((0, 0), |f| (f.plan.eval_episodes, f.plan.final_episodes));
    let _ = writeln!(
        md,
        "\n- **zoo**: rl-baselines3-zoo's benchmark.md (one trained agent per cell, \
         deterministic, about 150,000 evaluation steps; LunarLanderContinuous there is Box2D's \
         v2, FetchReach v1, CartPole the discrete one), at its budget (`n_timesteps` of its \
         hyperparams). It publishes no SAC figure for FetchReach (TQC's is -1.66 ± 0.87).\n\
         - **dojo**: each seed trains for the budget with dojo's zoo preset; its figure is the \
         mean return of {final_n} deterministic episodes at the end (and the success rate on \
         FetchReach). The cell's figure is the mean ± standard deviation of those over seeds.\n\
         - **solved at**: the first periodic evaluation ({eval_n} deterministic episodes every \
         {} env steps; after the PPO rollout that passes each multiple) at the threshold \
         (Pendulum -200, LunarLander 200, CartPole 475, FetchReach success 0.9). Median over \
         seeds, a seed that never reaches it counting as never; (k/n): seeds that reached it.\n\
         - **wall s**, **steps/s**: per run (mean over seeds): building, training and the \
         periodic evaluations, one thread per run.\n\
         - **at or above zoo**: the mean over seeds against the zoo's figure; \"within the \
         zoo's std\" when below it by less than the zoo's standard deviation.\n\
         - In `{data}`: `curves.csv`, every periodic evaluation of every run; `curves.svg`, \
         their mean over seeds per algorithm; `runs.csv`, each run's final evaluation and \
         speed.",
        cadence.join("; "),
        data = p.data_dir,
    );
    let failures: Vec<_> = finished.iter().filter(|f| f.outcome.is_err()).collect();
    if !failures.is_empty() {
        let _ = writeln!(md, "\n## Failed runs\n");
        for f in failures {
            let _ = writeln!(md, "- {}", run_line(f));
        }
    }
    md
}

/// Every periodic evaluation of every run: `env,algo,seed,step,eval_mean,eval_std,success_rate,wall_s`.
pub fn curves_csv(finished: &[Finished]) -> String {
    let mut csv = "env,algo,seed,step,eval_mean,eval_std,success_rate,wall_s\n".to_owned();
    for f in finished {
        let Ok(r) = &f.outcome else { continue };
        for p in &r.curve {
            let success = p.success_rate.map_or(String::new(), |s| s.to_string());
            let _ = writeln!(
                csv,
                "{},{},{},{},{},{},{success},{:.3}",
                f.plan.cell.env, f.plan.cell.algo, f.plan.seed, p.step, p.mean, p.std, p.wall_s
            );
        }
    }
    csv
}

/// Each run's final evaluation and speed, at full precision:
/// `env,algo,seed,steps,final_mean,final_std,final_success,wall_s,steps_per_sec`.
pub fn runs_csv(finished: &[Finished]) -> String {
    let mut csv =
        "env,algo,seed,steps,final_mean,final_std,final_success,wall_s,steps_per_sec\n".to_owned();
    for f in finished {
        let Ok(r) = &f.outcome else { continue };
        let e = &r.final_eval;
        let success = e.success_rate.map_or(String::new(), |s| s.to_string());
        let _ = writeln!(
            csv,
            "{},{},{},{},{},{},{success},{:.3},{:.1}",
            f.plan.cell.env,
            f.plan.cell.algo,
            f.plan.seed,
            r.steps,
            e.mean_return,
            e.std_return,
            r.wall_s,
            r.steps_per_sec()
        );
    }
    csv
}

/// Writes `text` to `path` through a temporary file beside it, creating the directory, so an
/// interrupted write never leaves half a table behind.
pub fn write_file(path: &Path, text: &str) -> Result<(), ZooError> {
    let io = |source| ZooError::Io {
        path: path.display().to_string(),
        source,
    };
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, text).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thousands_and_dates_read_right() {
        assert_eq!(thousands(0), "0");
        assert_eq!(thousands(20_000), "20,000");
        assert_eq!(thousands(1_000_000), "1,000,000");
        let d = utc_now();
        assert!(
            d.starts_with("20") && d.ends_with("UTC") && d.len() == 20,
            "{d}"
        );
    }
}
