//! Writes, for every registered environment, the GIF the server's RenderEpisode would send for
//! a seeded episode of random actions, with those actions, for the Python package's rendering
//! test (`envs/python/tests/test_render.py`): it replays the actions through `dojo_envs` with
//! `render_mode="rgb_array"` and must see the GIF's pixels, up to its fixed palette.
//!
//! `cargo run --release --example python_gifs -- OUT_DIR` writes `OUT_DIR/index.json` and one
//! `OUT_DIR/<id>.gif` per environment.
//!
//! The GIF is made by `dojo::render::gif`, the function RenderEpisode calls on the frames of its
//! episode, at the default width (`width` 0). Actions are float bit patterns (`f32::to_bits`).

use std::error::Error;
use std::path::PathBuf;

use dojo::render::{DEFAULT_WIDTH, gif};
use dojo_envs::{ENVS, Params, ResetOptions, make};
use rand::SeedableRng;
use serde_json::{Map, Value, json};

/// Steps of each episode at most (fewer when it ends first).
const STEPS: usize = 40;
/// Seed of the reset and of the actions.
const SEED: u64 = 11;

fn main() -> Result<(), Box<dyn Error>> {
    let out = PathBuf::from(
        std::env::args()
            .nth(1)
            .ok_or("usage: python_gifs OUT_DIR")?,
    );
    std::fs::create_dir_all(&out)?;
    let mut index = Map::new();
    for entry in ENVS {
        let mut env = make(entry.id, &Params::new())?;
        let space = env.spec().action_space.clone();
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(SEED);
        env.reset(Some(SEED), &ResetOptions::default())?;
        let mut frames = vec![env.frame()];
        let mut actions = Vec::new();
        for _ in 0..STEPS {
            let mut action = vec![0.0; space.dim()];
            space.sample(&mut rng, &mut action);
            let done = env.step(&action)?.done();
            frames.push(env.frame());
            actions.push(action.iter().map(|a| a.to_bits()).collect::<Vec<_>>());
            if done {
                break;
            }
        }
        let file = format!("{}.gif", entry.id);
        std::fs::write(out.join(&file), gif(&frames, 0)?)?;
        index.insert(
            entry.id.to_owned(),
            json!({"seed": SEED, "width": DEFAULT_WIDTH, "actions": actions, "gif": file}),
        );
    }
    std::fs::write(out.join("index.json"), Value::Object(index).to_string())?;
    Ok(())
}
