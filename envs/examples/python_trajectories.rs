//! Writes reference trajectories of every registered environment, bit for bit, for the Python
//! package's equivalence test (`envs/python/tests/test_equivalence.py`), which replays the actions
//! through `dojo_envs` and must see the same observations, rewards and flags.
//!
//! `cargo run --release -p dojo-envs --example python_trajectories -- OUT.json`
//!
//! Floats are written as their bit patterns (`f32::to_bits`, `f64::to_bits`) so that no decimal
//! conversion can hide or invent a difference. Actions are drawn uniformly from 1.2 times the
//! action space, so clipping is exercised too.

use std::error::Error;

use dojo_envs::{ActionSpace, ENVS, Params, ResetOptions, make, make_vec};
use rand::{RngExt, SeedableRng};
use serde_json::{Value, json};

/// Steps recorded from the single environment, across as many episodes as they span.
const SINGLE_STEPS: usize = 300;
/// Copies and steps recorded from the vectorised environment.
const VEC_ENVS: usize = 3;
const VEC_STEPS: usize = 250;
/// Seed of the first reset; the single env continues its stream on later resets.
const SEED: u64 = 7;

fn bits32(x: &[f32]) -> Value {
    x.iter().map(|v| v.to_bits()).collect()
}

/// Random actions for every copy in `out`: box actions drawn from 1.2 times the box, so that
/// clipping is exercised too; discrete ones uniform among the actions.
fn random_actions(rng: &mut rand_pcg::Pcg64Mcg, space: &ActionSpace, out: &mut [f32]) {
    let ActionSpace::Box(space) = space else {
        for a in out.chunks_exact_mut(1) {
            space.sample(rng, a);
        }
        return;
    };
    let d = space.dim();
    for (i, a) in out.iter_mut().enumerate() {
        let (lo, hi) = (space.low[i % d], space.high[i % d]);
        let mid = 0.5 * (lo + hi);
        *a = rng.random_range(mid + 1.2 * (lo - mid)..mid + 1.2 * (hi - mid));
    }
}

fn single(id: &str, rng: &mut rand_pcg::Pcg64Mcg) -> Result<Value, Box<dyn Error>> {
    let mut env = make(id, &Params::new())?;
    let space = env.spec().action_space.clone();
    let mut action = vec![0.0; space.dim()];
    let mut episodes = Vec::new();
    let mut seed = Some(SEED);
    let mut recorded = 0;
    while recorded < SINGLE_STEPS {
        let reset_obs = bits32(env.reset(seed.take(), &ResetOptions::default())?);
        let mut steps = Vec::new();
        while recorded < SINGLE_STEPS {
            random_actions(rng, &space, &mut action);
            let step = env.step(&action)?;
            recorded += 1;
            steps.push(json!({
                "a": bits32(&action),
                "o": bits32(step.observation),
                "r": step.reward.to_bits(),
                "term": step.terminated,
                "trunc": step.truncated,
            }));
            if step.done() {
                break;
            }
        }
        episodes.push(json!({"reset_obs": reset_obs, "steps": steps}));
    }
    Ok(json!({"seed": SEED, "episodes": episodes}))
}

fn vector(id: &str, rng: &mut rand_pcg::Pcg64Mcg) -> Result<Value, Box<dyn Error>> {
    let mut env = make_vec(id, &Params::new(), VEC_ENVS)?;
    let space = env.spec().action_space.clone();
    let mut actions = vec![0.0; space.dim() * VEC_ENVS];
    let reset_obs = bits32(env.reset(Some(SEED))?);
    let mut steps = Vec::with_capacity(VEC_STEPS);
    for _ in 0..VEC_STEPS {
        random_actions(rng, &space, &mut actions);
        let s = env.step(&actions)?;
        steps.push(json!({
            "a": bits32(&actions),
            "o": bits32(s.observations),
            "r": s.rewards.iter().map(|r| r.to_bits()).collect::<Vec<_>>(),
            "term": s.terminated,
            "trunc": s.truncated,
            "final_o": bits32(s.final_observations),
        }));
    }
    Ok(json!({"num_envs": VEC_ENVS, "seed": SEED, "reset_obs": reset_obs, "steps": steps}))
}

fn main() -> Result<(), Box<dyn Error>> {
    let out = std::env::args()
        .nth(1)
        .ok_or("usage: python_trajectories OUT.json")?;
    let mut envs = serde_json::Map::new();
    for (k, e) in ENVS.iter().enumerate() {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(1000 + k as u64);
        let single = single(e.id, &mut rng)?;
        let vector = vector(e.id, &mut rng)?;
        envs.insert(e.id.to_owned(), json!({"single": single, "vector": vector}));
    }
    std::fs::write(&out, serde_json::to_vec(&Value::Object(envs))?)
        .map_err(|e| format!("writing {out}: {e}"))?;
    Ok(())
}
