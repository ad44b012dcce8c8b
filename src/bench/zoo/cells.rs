//! The cells of the benchmark: which algorithm on which environment, at what budget, against
//! which published figure, and how a run of one is planned (budget, cadence, episodes).

use std::fmt;

use crate::algo::{self, Algo, HyperParams, LearnerSpec};

use super::ZooError;

/// When an environment counts as solved.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Solved {
    /// Mean evaluation return at least this.
    Return(f64),
    /// Evaluation success rate at least this (goal environments, whose return says little).
    Success(f64),
}

impl Solved {
    /// Whether an evaluation with this mean return and success rate meets the threshold.
    pub fn reached(self, mean_return: f64, success_rate: Option<f64>) -> bool {
        match self {
            Solved::Return(r) => mean_return >= r,
            Solved::Success(s) => success_rate.is_some_and(|x| x >= s),
        }
    }
}

impl fmt::Display for Solved {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Solved::Return(r) => write!(f, "return {r}"),
            Solved::Success(s) => write!(f, "success {s}"),
        }
    }
}

/// One environment x algorithm of the zoo's table.
#[derive(Debug, Clone, PartialEq)]
pub struct ZooCell {
    /// dojo's environment id.
    pub env: &'static str,
    /// Algorithm.
    pub algo: Algo,
    /// The zoo's training budget (`n_timesteps` in its hyperparams/<algo>.yml), env steps.
    pub budget: u64,
    /// The zoo's published mean evaluation return (None where it publishes none).
    pub zoo_mean: Option<f64>,
    /// The zoo's published standard deviation of the evaluation returns.
    pub zoo_std: Option<f64>,
    /// When the environment counts as solved.
    pub solved_threshold: Solved,
    /// Periodic evaluation cadence, env steps.
    pub eval_every: u64,
}

/// The zoo's evaluation cadence: rl_zoo3/train.py's `--eval-freq` default (25,000 env steps,
/// 5 episodes, deterministic).
pub const ZOO_EVAL_EVERY: u64 = 25_000;
/// Episodes of a periodic evaluation: rl_zoo3/train.py's `--eval-episodes` default.
pub const EVAL_EPISODES: u32 = 5;
/// Episodes of the final evaluation, as in the zoo's own reports of single runs.
pub const FINAL_EPISODES: u32 = 10;
/// Pendulum and FetchReach train for 20,000 steps, less than one zoo cadence, so they are
/// evaluated every 2,000 steps: ten points per curve and the solved step to within 10% of the
/// budget, for half as many evaluation steps as training steps (5 x 200 per 2,000 on
/// Pendulum). PPO's 100,000 steps on Pendulum and CartPole use it too, so that each
/// environment's panel of the plot has one cadence.
pub const SHORT_EVAL_EVERY: u64 = 2_000;

const PENDULUM_V1: &str = "Pendulum-v1";
const LUNAR_V3: &str = "LunarLanderContinuous-v3";
const CARTPOLE_V1: &str = "CartPole-v1";
const FETCH_V4: &str = "FetchReach-v4";
const PENDULUM: Solved = Solved::Return(-200.0);
const LUNAR: Solved = Solved::Return(200.0);
const CARTPOLE: Solved = Solved::Return(475.0);
const FETCH: Solved = Solved::Success(0.9);

const fn cell(
    env: &'static str,
    algo: Algo,
    budget: u64,
    zoo: Option<(f64, f64)>,
    solved_threshold: Solved,
    eval_every: u64,
) -> ZooCell {
    let (zoo_mean, zoo_std) = match zoo {
        Some((m, s)) => (Some(m), Some(s)),
        None => (None, None),
    };
    ZooCell {
        env,
        algo,
        budget,
        zoo_mean,
        zoo_std,
        solved_threshold,
        eval_every,
    }
}

/// Every cell, in the order the table shows them.
///
/// Figures: rl-baselines3-zoo's benchmark.md (DLR-RM/rl-baselines3-zoo, last changed in commit
/// 61a0d13, 2023-04-11: one trained agent per cell, deterministic, over about 150,000
/// evaluation steps; LunarLanderContinuous there is Box2D's v2). Budgets: its
/// hyperparams/{sac,td3,ddpg,ppo}.yml `n_timesteps`. The zoo publishes no SAC figure for
/// FetchReach (only TQC's, -1.659 +- 0.873 on FetchReach-v1 at 20k), so that row has none;
/// its budget is sac.yml's FetchReach-v1 entry. CartPole's figure is the zoo's discrete
/// CartPole-v1, which dojo's continuous-force CartPole reproduces at actions of +-1. Kept
/// aligned by column (so rustfmt leaves it) to read against the zoo's table.
#[rustfmt::skip]
pub const CELLS: [ZooCell; 10] = [
    cell(PENDULUM_V1, Algo::Sac,     20_000, Some((-156.995,  88.714)), PENDULUM, SHORT_EVAL_EVERY),
    cell(PENDULUM_V1, Algo::Td3,     20_000, Some((-151.855,  90.227)), PENDULUM, SHORT_EVAL_EVERY),
    cell(PENDULUM_V1, Algo::Ddpg,    20_000, Some((-152.099,  94.282)), PENDULUM, SHORT_EVAL_EVERY),
    cell(PENDULUM_V1, Algo::Ppo,    100_000, Some((-172.225, 104.159)), PENDULUM, SHORT_EVAL_EVERY),
    cell(LUNAR_V3,    Algo::Sac,    500_000, Some(( 260.390,  65.467)), LUNAR,    ZOO_EVAL_EVERY),
    cell(LUNAR_V3,    Algo::Td3,    300_000, Some(( 207.451,  67.562)), LUNAR,    ZOO_EVAL_EVERY),
    cell(LUNAR_V3,    Algo::Ddpg,   300_000, Some(( 230.217,  92.372)), LUNAR,    ZOO_EVAL_EVERY),
    cell(LUNAR_V3,    Algo::Ppo,  1_000_000, Some(( 270.863,  32.072)), LUNAR,    ZOO_EVAL_EVERY),
    cell(CARTPOLE_V1, Algo::Ppo,    100_000, Some(( 500.000,   0.000)), CARTPOLE, SHORT_EVAL_EVERY),
    cell(FETCH_V4,    Algo::Sac,     20_000, None,                      FETCH,    SHORT_EVAL_EVERY),
];

/// The cells whose environment is in `envs` and algorithm in `algos` (`None`: all), in table
/// order; a name that matches no cell is an error naming what there is.
pub fn select(
    envs: Option<&[String]>,
    algos: Option<&[Algo]>,
) -> Result<Vec<&'static ZooCell>, ZooError> {
    if let Some(envs) = envs
        && let Some(e) = envs.iter().find(|e| !CELLS.iter().any(|c| c.env == *e))
    {
        let mut known: Vec<_> = CELLS.iter().map(|c| c.env).collect();
        known.dedup();
        return Err(ZooError::NoCell(format!(
            "no cell has environment {:?}; the environments are {}",
            dojo_envs::shorten(e),
            known.join(", ")
        )));
    }
    let cells: Vec<_> = CELLS
        .iter()
        .filter(|c| envs.is_none_or(|e| e.iter().any(|e| e == c.env)))
        .filter(|c| algos.is_none_or(|a| a.contains(&c.algo)))
        .collect();
    if cells.is_empty() {
        return Err(ZooError::NoCell(
            "no cell has that environment and algorithm".to_owned(),
        ));
    }
    Ok(cells)
}

/// One run of a cell: what to train and how to evaluate it.
#[derive(Debug, Clone)]
pub struct RunPlan {
    /// The cell.
    pub cell: &'static ZooCell,
    /// Seed of the run.
    pub seed: u64,
    /// Env steps to train for (PPO trains in whole rollouts and may pass it).
    pub budget: u64,
    /// Hyperparameters on top of dojo's zoo preset (none at full size).
    pub hyperparams: HyperParams,
    /// Periodic evaluation cadence, env steps.
    pub eval_every: u64,
    /// Episodes per periodic evaluation.
    pub eval_episodes: u32,
    /// Episodes of the final evaluation.
    pub final_episodes: u32,
}

impl RunPlan {
    /// The full-size run of `cell`, or with `quick` a tiny one of the same shape: 2,000
    /// steps off-policy (learning from step 1,500, so 500 updates; a
    /// buffer of the budget, which a run of the budget never wraps), one rollout of PPO,
    /// evaluations of 2 episodes every 1,000 steps (or once, at the end of a shorter run).
    pub fn new(cell: &'static ZooCell, seed: u64, quick: bool) -> Result<RunPlan, ZooError> {
        let full = RunPlan {
            cell,
            seed,
            budget: cell.budget,
            hyperparams: HyperParams::new(),
            eval_every: cell.eval_every,
            eval_episodes: EVAL_EPISODES,
            final_episodes: FINAL_EPISODES,
        };
        if !quick {
            return Ok(full);
        }
        let config = algo::resolve(&full.learner_spec())?.config;
        let whole = |name: &str| config.get(name).and_then(serde_json::Value::as_u64);
        let mut hyperparams = HyperParams::new();
        let budget = match cell.algo {
            Algo::Ppo | Algo::A2c => match (whole("n_steps"), whole("n_envs")) {
                (Some(n_steps), Some(n_envs)) => n_steps * n_envs,
                _ => return Err(ZooError::Config("n_steps and n_envs".to_owned())),
            },
            // Whole episodes: one unit, however long its episodes are.
            Algo::Reinforce => 1,
            Algo::Sac | Algo::Td3 | Algo::Ddpg | Algo::Dqn => {
                const QUICK: u64 = 2_000;
                hyperparams.insert("learning_starts".into(), (QUICK * 3 / 4).into());
                hyperparams.insert("buffer_size".into(), QUICK.into());
                QUICK
            }
        };
        Ok(RunPlan {
            budget,
            hyperparams,
            // At least one evaluation in a run shorter than 1,000 steps (CartPole's rollout).
            eval_every: budget.min(1_000),
            eval_episodes: 2,
            final_episodes: 2,
            ..full
        })
    }

    /// The learner this run trains.
    pub fn learner_spec(&self) -> LearnerSpec {
        LearnerSpec {
            algo: self.cell.algo,
            env_id: self.cell.env.to_owned(),
            env_params: Default::default(),
            hyperparams: self.hyperparams.clone(),
            seed: self.seed,
            total_steps: self.budget,
        }
    }

    /// The seed of the final evaluation: `dojo train`'s, so that `dojo train --seed S --steps
    /// B --json` of a full-size run reports the same final figure.
    pub fn final_seed(&self) -> u64 {
        self.seed.wrapping_add(1_000_003)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_cell_resolves_and_its_cadence_gives_several_points() {
        for c in &CELLS {
            let plan = RunPlan::new(c, 0, false).expect("plan");
            algo::resolve(&plan.learner_spec()).expect("resolves");
            assert!(c.budget / c.eval_every >= 10, "{c:?}");
            let quick = RunPlan::new(c, 0, true).expect("quick plan");
            algo::resolve(&quick.learner_spec()).expect("quick resolves");
            assert!(quick.budget <= 20_000, "{quick:?}");
        }
    }

    #[test]
    fn selection_names_what_there_is() {
        let pendulum = ["Pendulum-v1".to_owned()];
        let cells = select(Some(&pendulum), Some(&[Algo::Sac, Algo::Ppo])).expect("cells");
        assert_eq!(cells.len(), 2);
        let e = select(Some(&["Nope-v0".to_owned()]), None).expect_err("unknown env");
        assert!(e.to_string().contains("LunarLanderContinuous-v3"), "{e}");
        assert!(select(Some(&["FetchReach-v4".to_owned()]), Some(&[Algo::Ppo])).is_err());
    }

    #[test]
    fn solved_reads_the_right_figure() {
        assert!(PENDULUM.reached(-150.0, None) && !PENDULUM.reached(-250.0, None));
        assert!(FETCH.reached(-30.0, Some(0.9)) && !FETCH.reached(0.0, Some(0.5)));
        assert!(!FETCH.reached(0.0, None));
    }
}
