//! What `algo::resolve` says a learner will take is what building it allocates, within 5%.
//!
//! The server admits jobs by these figures (`max_memory`), so an estimate far below the truth
//! would let jobs exhaust the machine, and one far above would refuse jobs that fit. A counting
//! global allocator measures the bytes a build leaves allocated on this thread.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use dojo::algo::{self, Algo, LearnerSpec};
use dojo_envs::Params;
use serde_json::json;

struct Counting;

thread_local! {
    static LIVE: Cell<i64> = const { Cell::new(0) };
}

// SAFETY: defers to the system allocator; only adds a thread-local counter, which needs
// no allocation itself (const-initialised Cell).
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = LIVE.try_with(|c| c.set(c.get() + layout.size() as i64));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        let _ = LIVE.try_with(|c| c.set(c.get() - layout.size() as i64));
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = LIVE.try_with(|c| c.set(c.get() + new_size as i64 - layout.size() as i64));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn spec(algo: Algo, env: &str, hyperparams: &[(&str, serde_json::Value)]) -> LearnerSpec {
    LearnerSpec {
        algo,
        env_id: env.to_owned(),
        env_params: Params::new(),
        hyperparams: hyperparams
            .iter()
            .map(|(k, v)| ((*k).to_owned(), v.clone()))
            .collect(),
        seed: 0,
        total_steps: 1000,
    }
}

#[test]
fn resolved_memory_matches_what_a_build_allocates() {
    let cases = [
        spec(Algo::Sac, "Pendulum-v1", &[("buffer_size", json!(20_000))]),
        spec(
            Algo::Sac,
            "LunarLanderContinuous-v3",
            &[
                ("use_value_network", json!(true)),
                ("batch_size", json!(512)),
            ],
        ),
        spec(Algo::Td3, "Pendulum-v1", &[]),
        spec(Algo::Ddpg, "Pendulum-v1", &[("net_arch", json!([64, 64]))]),
        spec(Algo::Ppo, "Pendulum-v1", &[("net_arch", json!([256, 256]))]),
        spec(Algo::Sac, "FetchReach-v4", &[]),
        spec(Algo::Dqn, "MountainCar-v0", &[]),
        spec(
            Algo::Dqn,
            "LunarLander-v3",
            &[
                ("prioritized_replay", json!(true)),
                ("dueling", json!(true)),
                ("double_q", json!(true)),
                ("buffer_size", json!(20_000)),
            ],
        ),
    ];
    // The estimate counts the packed weights of the AVX-512 kernels; elsewhere they are not
    // allocated and the estimate is an upper bound.
    let slack = if avx512() { 1.05 } else { 1.6 };
    for case in cases {
        let what = format!("{} on {} {:?}", case.algo, case.env_id, case.hyperparams);
        let resolved = algo::resolve(&case).expect("resolve");
        let estimate = (resolved.buffer_bytes + resolved.model_bytes) as f64;
        let before = LIVE.with(Cell::get);
        let learner = algo::build(case).expect("build");
        let actual = (LIVE.with(Cell::get) - before) as f64;
        drop(learner);
        println!(
            "{what}: estimate {:.2} MB, allocated {:.2} MB",
            estimate / 1e6,
            actual / 1e6
        );
        assert!(
            (0.95 * actual..=slack * actual).contains(&estimate),
            "{what}: estimate {estimate} bytes against {actual} allocated"
        );
    }
}

fn avx512() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}
