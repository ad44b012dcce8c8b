//! Runs a uniformly random policy on an environment and prints each episode's return.
//!
//! `cargo run --release -p dojo-envs --example random_agent -- CartPole-v1 5`

use dojo_envs::{Params, ResetOptions, make};
use rand::SeedableRng;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let id = args.next().unwrap_or_else(|| "Pendulum-v1".to_owned());
    let episodes: u32 = args.next().map(|n| n.parse()).transpose()?.unwrap_or(3);
    let mut env = make(&id, &Params::new())?;
    let space = env.spec().action_space.clone();
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(0);
    let mut action = vec![0.0; space.dim()];
    for episode in 0..episodes {
        env.reset(Some(u64::from(episode)), &ResetOptions::default())?;
        let (mut ret, mut len) = (0.0, 0);
        loop {
            space.sample(&mut rng, &mut action);
            let step = env.step(&action)?;
            ret += step.reward;
            len += 1;
            if step.done() {
                break;
            }
        }
        println!("{id} episode {episode}: return {ret:.1} over {len} steps");
    }
    Ok(())
}
