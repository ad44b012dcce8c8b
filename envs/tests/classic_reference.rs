//! MountainCar-v0 and Acrobot-v1 against transitions recorded from Gymnasium 1.4
//! (`envs/tests/record_reference.py` wrote `envs/tests/data/*.csv`, every float with `repr`):
//! random play from seeded resets plus edge states (walls, speed limits, the goal), each
//! step's next state and observation compared with Gymnasium's.
//!
//! Both are Gymnasium's bit for bit: the same float64 operations in the same order. For
//! MountainCar `math.cos` is the C library's `cos`, as Rust's is; Acrobot takes `sin`/`cos`
//! from numpy, whose float64 results matched the C library's on every recorded row (a numpy
//! whose vectorised versions rounded differently would show here as a difference of an ulp).

use std::path::Path;

use dojo_envs::{acrobot, mountain_car};

fn rows(name: &str) -> Vec<Vec<f64>> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(name);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path:?}: {e}"));
    text.lines()
        .skip(1)
        .map(|l| {
            l.split(',')
                .map(|v| v.parse().unwrap_or_else(|e| panic!("{v}: {e}")))
                .collect()
        })
        .collect()
}

#[test]
fn mountain_car_steps_as_gymnasium_does_bit_for_bit() {
    let data = rows("mountain_car_v0_transitions.csv");
    assert!(data.len() > 600);
    let (mut walls, mut goals) = (0, 0);
    for (i, r) in data.iter().enumerate() {
        let state = mountain_car::State {
            position: r[0],
            velocity: r[1],
        };
        let (next, reward, terminated) = mountain_car::step(state, r[2] as usize, 0.0);
        assert_eq!(reward, r[3], "row {i}");
        assert_eq!(terminated, r[4] == 1.0, "row {i}");
        assert_eq!(
            (next.position.to_bits(), next.velocity.to_bits()),
            (r[5].to_bits(), r[6].to_bits()),
            "row {i}: {next:?} vs ({}, {})",
            r[5],
            r[6]
        );
        let obs = mountain_car::observe(next);
        assert_eq!(
            [f64::from(obs[0]), f64::from(obs[1])],
            [r[7], r[8]],
            "row {i}"
        );
        walls += usize::from(next.position == mountain_car::MIN_POSITION);
        goals += usize::from(terminated);
    }
    assert!(
        walls >= 3 && goals >= 3,
        "the edge rows: {walls} at the wall, {goals} at the goal"
    );
}

#[test]
fn acrobot_steps_as_gymnasium_does_bit_for_bit() {
    let data = rows("acrobot_v1_transitions.csv");
    assert!(data.len() > 400);
    let (mut ends, mut limited) = (0, 0);
    for (i, r) in data.iter().enumerate() {
        let state = [r[0], r[1], r[2], r[3]];
        let (next, reward, terminated) = acrobot::step(state, r[4] as usize);
        assert_eq!(reward, r[5], "row {i}");
        assert_eq!(terminated, r[6] == 1.0, "row {i}");
        let want = [r[7], r[8], r[9], r[10]];
        assert_eq!(
            next.map(f64::to_bits),
            want.map(f64::to_bits),
            "row {i}: {next:?} vs {want:?}"
        );
        let obs = acrobot::observe(&next).map(f64::from);
        assert_eq!(obs.as_slice(), &r[11..17], "row {i}");
        ends += usize::from(terminated);
        limited +=
            usize::from(next[2].abs() == acrobot::MAX_VEL_1 || next[3].abs() == acrobot::MAX_VEL_2);
    }
    assert!(
        ends >= 2 && limited >= 2,
        "edge rows: {ends} at the goal, {limited} at a speed limit"
    );
}

/// The registered environments (`make`) step the recorded rows as the functions do: the
/// reset state, the discrete action as one float, the observation, reward and termination.
#[test]
fn the_registered_environments_reproduce_the_recorded_rows() {
    use dojo_envs::{Params, ResetOptions, make};
    for (id, file, state_len) in [
        (mountain_car::ID, "mountain_car_v0_transitions.csv", 2),
        (acrobot::ID, "acrobot_v1_transitions.csv", 4),
    ] {
        let mut env = make(id, &Params::new()).expect("make");
        let obs_len = env.spec().observation_space.dim();
        for (i, r) in rows(file).iter().enumerate() {
            // Recorded edge states may lie outside what a reset accepts (past a speed limit);
            // the functions above cover those.
            if env
                .reset(None, &ResetOptions::with_state(&r[..state_len]))
                .is_err()
            {
                continue;
            }
            let step = env.step(&[r[state_len] as f32]).expect("step");
            let base = state_len + 1;
            assert_eq!(step.reward, r[base], "{id} row {i}");
            assert_eq!(step.terminated, r[base + 1] == 1.0, "{id} row {i}");
            let obs_at = base + 2 + state_len;
            let want: Vec<f32> = r[obs_at..obs_at + obs_len]
                .iter()
                .map(|&x| x as f32)
                .collect();
            assert_eq!(step.observation, want.as_slice(), "{id} row {i}");
        }
    }
}
