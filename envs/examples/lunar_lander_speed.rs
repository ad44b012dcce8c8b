//! Steps per second of `LunarLanderContinuous-v3`, single and vectorised, on one core.
//!
//! `cargo run --release -p dojo-envs --example lunar_lander_speed [num_envs ...]`
//!
//! Actions are uniform random in [-1, 1]^2 (drawn before timing), so episodes are short and
//! resets (terrain, the no-op step) are part of the figure, as in EnvPool's benchmark. Then
//! whole episodes of Gymnasium's heuristic, which fly down, land and rest (about 200 steps each).

use std::time::Instant;

use dojo_envs::lunar_lander::heuristic;
use dojo_envs::{EnvRng, Params, ResetOptions, make, make_vec};
use rand::{RngExt, SeedableRng};

const STEPS: usize = 100_000;

fn actions(n: usize) -> Vec<f32> {
    let mut rng = EnvRng::seed_from_u64(7);
    (0..n).map(|_| rng.random_range(-1.0..1.0)).collect()
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let params = Params::new();
    let table = actions(2 * 65_536);

    let mut env = make("LunarLanderContinuous-v3", &params)?;
    env.reset(Some(0), &ResetOptions::default())?;
    let start = Instant::now();
    for t in 0..STEPS {
        let k = 2 * (t % 65_536);
        if env.step(&table[k..k + 2])?.done() {
            env.reset(None, &ResetOptions::default())?;
        }
    }
    let single = STEPS as f64 / start.elapsed().as_secs_f64();
    println!("single: {single:.0} steps/s");

    let mut obs = env.reset(Some(1), &ResetOptions::default())?.to_vec();
    let start = Instant::now();
    for _ in 0..STEPS / 4 {
        let step = env.step(&heuristic(&obs))?;
        let done = step.done();
        obs.copy_from_slice(step.observation);
        if done {
            obs.copy_from_slice(env.reset(None, &ResetOptions::default())?);
        }
    }
    let landing = (STEPS / 4) as f64 / start.elapsed().as_secs_f64();
    println!("heuristic episodes: {landing:.0} steps/s");

    let sizes: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    for n in if sizes.is_empty() {
        vec![16, 64]
    } else {
        sizes
    } {
        let mut venv = make_vec("LunarLanderContinuous-v3", &params, n)?;
        venv.reset(Some(0))?;
        let rounds = STEPS / n;
        let start = Instant::now();
        for t in 0..rounds {
            let k = (2 * n * t) % (table.len() - 2 * n);
            venv.step(&table[k..k + 2 * n])?;
        }
        let rate = (rounds * n) as f64 / start.elapsed().as_secs_f64();
        println!("vectorised x{n}: {rate:.0} steps/s");
    }
    Ok(())
}
