//! Finite-difference checks of every loss gradient the learners use: the critic (and SAC2's
//! value) regression, the deterministic actor through a critic, SAC's policy loss through the
//! squashed Gaussian and twin critics, the temperature loss, the categorical policy gradient
//! (REINFORCE, without and with its baseline), A2C's combined loss and DQN's
//! importance-weighted Huber TD loss (with and without the dueling head); and RMSprop's step
//! against PyTorch's formula computed by hand.
//!
//! The checker (kink-aware central differences, 2-norm relative error below 1e-2) is shared with
//! `ppo_losses.rs` in `gradcheck_common`.
//!
//! The `*_in_bf16` checks run the analytic gradient with the networks' products in bf16 on the
//! AMX tiles and compare it with central differences of the exact f32 loss (the networks'
//! `f32_copy`: a bf16 forward pass is piecewise constant at the scale of its rounding, so its
//! own differences mean nothing). Their tolerance is derived from the products' bound: a bf16
//! product's element is within `2 * 2^-8 * sum |a| |b|` of the exact one (each operand rounds
//! by 2^-8 relative, f32 accumulation adds far less), i.e. 2^-7 relative where the terms do not
//! cancel, and errors of the products on the gradient's path add to first order. So the
//! tolerance is the f32 check's 1e-2 plus `P * 2^-7`, `P` counting the bf16 products that feed
//! the gradient (forward and backward through each bf16 layer, stated per test). Where this
//! CPU lacks AMX-BF16 they print `SKIPPED <name>: <reason>` and pass, naming what did not run.

use dojo::algo::a2c::{A2cConfig, a2c_loss_backward, policy_network, value_network};
use dojo::algo::categorical::{PgScratch, policy_gradient_backward};
use dojo::algo::dqn::{TdScratch, fold_dueling, huber_td_backward, q_values};
use dojo::algo::noise::LearnRng;
use dojo::algo::policy::{
    SquashedSample, concat_rows, deterministic_actor, gaussian_actor, q_network,
};
use dojo::algo::ppo::value_loss_backward;
use dojo::algo::sac::{ActorScratch, sac_actor_backward, temperature_loss};
use dojo::algo::td3::{actor_loss_backward, critic_mse_backward};
use dojo::buffer::RolloutBatch;
use dojo::nn::{Mlp, MlpCache, Precision, detect_amx};
use dojo::nn::{Rmsprop, RmspropConfig};
use rand::{RngExt, SeedableRng};

mod gradcheck_common;
use gradcheck_common::{H, numeric_grad, rel_error, uniform};

const D: usize = 3;
const A: usize = 2;
const B: usize = 16;
const ARCH: [usize; 2] = [16, 16];
/// Hidden widths of the bf16 checks: two layers (32 -> 48 -> 40) wide enough on both sides to
/// run in bf16, between f32 ones (the 5-wide input, the narrow outputs).
const BF16_ARCH: [usize; 3] = [32, 48, 40];
/// A bf16 product's relative error where its terms do not cancel (see the module doc).
const BF16_PRODUCT: f64 = 1.0 / 128.0;

fn rng() -> LearnRng {
    LearnRng::seed_from_u64(11)
}

/// The network in `precision`; `None`, after saying so, where bf16 cannot run here.
fn in_precision(mut net: Mlp, precision: Precision, test: &str) -> Option<Mlp> {
    if precision == Precision::Bf16
        && let Err(reason) = detect_amx()
    {
        println!("SKIPPED {test}: {reason}");
        return None;
    }
    net.set_precision(precision).expect("detected above");
    Some(net)
}

fn check_critic_regression(precision: Precision, arch: &[usize], tolerance: f64, test: &str) {
    let mut rng = rng();
    let Some(mut critic) = in_precision(q_network(D, A, arch, &mut rng).unwrap(), precision, test)
    else {
        return;
    };
    let x = uniform(&mut rng, B * (D + A), 1.0);
    let y = uniform(&mut rng, B, 1.0);
    let mut cache = MlpCache::new(&critic, B);
    let mut d_q = vec![0.0; B];
    for scale in [1.0, 0.5] {
        critic_mse_backward(&mut critic, &mut cache, &x, &y, &mut d_q, B, scale);
        let analytic = critic.grads().to_vec();
        let numeric = numeric_grad(&critic.f32_copy(), |net| {
            let mut c = net.clone();
            let mut cache = MlpCache::new(&c, B);
            critic_mse_backward(&mut c, &mut cache, &x, &y, &mut [0.0; B], B, scale).0
        });
        if precision == Precision::Bf16 {
            // The products did run in bf16: the f32 network's gradient is not the same.
            let mut f32_critic = critic.f32_copy();
            let mut cache = MlpCache::new(&f32_critic, B);
            critic_mse_backward(&mut f32_critic, &mut cache, &x, &y, &mut [0.0; B], B, scale);
            assert_ne!(
                f32_critic.grads(),
                analytic.as_slice(),
                "bf16 changed nothing"
            );
        }
        let err = rel_error(&format!("critic loss ({precision})"), &analytic, &numeric);
        assert!(
            err < tolerance,
            "critic loss gradient off by {err:.2e} > {tolerance:.2e} (scale {scale}, {precision})"
        );
    }
}

#[test]
fn critic_regression_gradient() {
    check_critic_regression(Precision::F32, &ARCH, 1e-2, "critic_regression_gradient");
}

/// bf16 products on the gradient's path: the forward and the weight and input gradients of
/// each of the two bf16 layers, P = 6.
#[test]
fn critic_regression_gradient_in_bf16() {
    let tolerance = 1e-2 + 6.0 * BF16_PRODUCT;
    let test = "critic_regression_gradient_in_bf16";
    check_critic_regression(Precision::Bf16, &BF16_ARCH, tolerance, test);
}

fn check_actor_through_critic(precision: Precision, arch: &[usize], tolerance: f64, test: &str) {
    let mut rng = rng();
    let actor = deterministic_actor(D, A, arch, &mut rng).unwrap();
    let critic = q_network(D, A, arch, &mut rng).unwrap();
    let (Some(mut actor), Some(critic)) = (
        in_precision(actor, precision, test),
        in_precision(critic, precision, test),
    ) else {
        return;
    };
    let critic_f32 = critic.f32_copy();
    let obs = uniform(&mut rng, B * D, 1.0);
    let run = |actor: &mut Mlp, critic: &Mlp| {
        let mut ac = MlpCache::new(actor, B);
        let mut cc = MlpCache::new(critic, B);
        let (mut q_in, mut d_q, mut d_a) = (vec![0.0; B * (D + A)], vec![0.0; B], vec![0.0; B * A]);
        actor_loss_backward(
            actor,
            critic,
            &mut ac,
            &mut cc,
            &obs,
            &mut q_in,
            &mut d_q,
            &mut d_a,
            (D, A, B),
        )
    };
    let critic_grads_before = critic.grads().to_vec();
    run(&mut actor, &critic);
    assert_eq!(
        critic.grads(),
        critic_grads_before.as_slice(),
        "the critic's grads were touched"
    );
    let analytic = actor.grads().to_vec();
    let numeric = numeric_grad(&actor.f32_copy(), |net| run(&mut net.clone(), &critic_f32));
    let err = rel_error(
        &format!("actor through critic ({precision})"),
        &analytic,
        &numeric,
    );
    assert!(
        err < tolerance,
        "actor-through-critic gradient off by {err:.2e} > {tolerance:.2e} ({precision})"
    );
}

#[test]
fn deterministic_actor_gradient_through_critic() {
    let test = "deterministic_actor_gradient_through_critic";
    check_actor_through_critic(Precision::F32, &ARCH, 1e-2, test);
}

/// bf16 products on the gradient's path: the critic's two bf16 layers forward and input
/// gradients (4), the actor's forward and weight and input gradients (6), P = 10.
#[test]
fn deterministic_actor_gradient_through_critic_in_bf16() {
    let tolerance = 1e-2 + 10.0 * BF16_PRODUCT;
    let test = "deterministic_actor_gradient_through_critic_in_bf16";
    check_actor_through_critic(Precision::Bf16, &BF16_ARCH, tolerance, test);
}

fn check_sac_policy(precision: Precision, arch: &[usize], tolerance: f64, test: &str) {
    let mut rng = rng();
    let actor = gaussian_actor(D, A, arch, &mut rng).unwrap();
    let mut critics = [
        q_network(D, A, arch, &mut rng).unwrap(),
        q_network(D, A, arch, &mut rng).unwrap(),
    ];
    let obs = uniform(&mut rng, B * D, 1.0);
    // Shift critic 1's output so that each critic is the minimum on about half the rows, and the
    // gradient has to be routed through both.
    {
        let x = uniform(&mut rng, B * (D + A), 1.0);
        let q = |c: &Mlp| c.forward(&mut MlpCache::new(c, B), &x, B).to_vec();
        let mut gap: Vec<f32> = q(&critics[1])
            .iter()
            .zip(q(&critics[0]))
            .map(|(q2, q1)| q2 - q1)
            .collect();
        gap.sort_by(f32::total_cmp);
        let n = critics[0].num_params();
        critics[0].params_mut()[n - 1] += gap[B / 2];
    }
    let critics_f32 = critics.clone();
    let [c0, c1] = critics;
    let (Some(mut actor), Some(c0), Some(c1)) = (
        in_precision(actor, precision, test),
        in_precision(c0, precision, test),
        in_precision(c1, precision, test),
    ) else {
        return;
    };
    let critics = [c0, c1];
    let mut noise = SquashedSample::new(B, A);
    noise.fill_noise(&mut rng, B * A);
    let eps = noise.eps.clone();
    let alpha = 0.3;
    let run = |actor: &mut Mlp, critics: &[Mlp; 2]| {
        let mut ac = MlpCache::new(actor, B);
        let mut cc = [MlpCache::new(&critics[0], B), MlpCache::new(&critics[1], B)];
        let mut pi = SquashedSample::new(B, A);
        pi.eps.copy_from_slice(&eps);
        let head = actor.forward(&mut ac, &obs, B);
        pi.squash(head, A, B);
        let (mut q_in, mut min_q, mut argmin) =
            (vec![0.0; B * (D + A)], vec![0.0; B], vec![0u8; B]);
        let mut q_values = [vec![0.0; B], vec![0.0; B]];
        let mut rows = vec![0; B];
        let (mut d_q, mut d_a, mut d_lp, mut d_h) = (
            vec![0.0; B],
            vec![0.0; B * A],
            vec![0.0; B],
            vec![0.0; B * 2 * A],
        );
        let scratch = ActorScratch {
            q_input: &mut q_in,
            min_q: &mut min_q,
            argmin: &mut argmin,
            rows: &mut rows,
            q_values: &mut q_values,
            d_q: &mut d_q,
            d_actions: &mut d_a,
            d_log_prob: &mut d_lp,
            d_head: &mut d_h,
        };
        let loss = sac_actor_backward(
            false,
            actor,
            critics,
            &mut ac,
            &mut cc,
            &pi,
            &obs,
            alpha,
            scratch,
            (D, A, B),
        );
        (loss, argmin)
    };
    let (_, argmin) = run(&mut actor, &critics);
    assert!(
        argmin.contains(&0) && argmin.contains(&1),
        "both critics should be the minimum somewhere: {argmin:?}"
    );
    let analytic = actor.grads().to_vec();
    let numeric = numeric_grad(&actor.f32_copy(), |net| {
        run(&mut net.clone(), &critics_f32).0
    });
    let err = rel_error(&format!("SAC policy ({precision})"), &analytic, &numeric);
    assert!(
        err < tolerance,
        "SAC policy gradient off by {err:.2e} > {tolerance:.2e} ({precision})"
    );
}

#[test]
fn sac_policy_gradient_through_squashed_gaussian_and_twin_critics() {
    let test = "sac_policy_gradient_through_squashed_gaussian_and_twin_critics";
    check_sac_policy(Precision::F32, &ARCH, 1e-2, test);
}

/// bf16 products on the gradient's path: each critic's two bf16 layers forward and input
/// gradients (each row goes back through one critic: 4), the actor's forward and weight and
/// input gradients (6), P = 10.
#[test]
fn sac_policy_gradient_in_bf16() {
    let tolerance = 1e-2 + 10.0 * BF16_PRODUCT;
    check_sac_policy(
        Precision::Bf16,
        &BF16_ARCH,
        tolerance,
        "sac_policy_gradient_in_bf16",
    );
}

#[test]
fn squashed_gaussian_log_prob_matches_its_density() {
    // log pi(a) of the tanh-squashed Gaussian integrates to 1 over a: check in one dimension on
    // a grid, which catches a wrong normaliser or a wrong change of variables.
    let (mean, log_std) = (0.3f32, -0.7f32);
    let mut sample = SquashedSample::new(1, 1);
    let n = 20_000;
    let mut total = 0.0;
    for k in 0..n {
        let a = -1.0 + (k as f64 + 0.5) * 2.0 / n as f64;
        let u = (0.5 * ((1.0 + a) / (1.0 - a)).ln()) as f32; // atanh
        sample.eps[0] = (u - mean) / log_std.exp();
        sample.squash(&[mean, log_std], 1, 1);
        total += f64::from(sample.log_prob[0]).exp() * 2.0 / n as f64;
    }
    assert!((total - 1.0).abs() < 1e-3, "density integrates to {total}");
}

#[test]
fn temperature_gradient() {
    let log_prob = [-1.3f32, 0.2, -0.4, 2.0];
    let (target, log_alpha) = (-2.0f32, 0.37f32);
    let (_, grad) = temperature_loss(log_alpha, &log_prob, target);
    let f = |x: f32| temperature_loss(x, &log_prob, target).0;
    let numeric = (f(log_alpha + H) - f(log_alpha - H)) / (2.0 * f64::from(H));
    assert!(
        (f64::from(grad) - numeric).abs() < 1e-4,
        "{grad} vs {numeric}"
    );
    // Entropy above target (log pi + target < 0) must push alpha down: gradient > 0.
    let (_, g) = temperature_loss(0.0, &[-3.0, -3.0], -1.0);
    assert!(g > 0.0);
}

#[test]
fn value_regression_gradient() {
    // SAC2's value loss is the critic regression on V(s): same function, input of width D.
    let mut rng = rng();
    let mut value = q_network(D, 0, &ARCH, &mut rng).unwrap();
    let obs = uniform(&mut rng, B * D, 1.0);
    let target = uniform(&mut rng, B, 2.0);
    let mut cache = MlpCache::new(&value, B);
    critic_mse_backward(&mut value, &mut cache, &obs, &target, &mut [0.0; B], B, 0.5);
    let analytic = value.grads().to_vec();
    let numeric = numeric_grad(&value, |net| {
        let mut v = net.clone();
        let mut cache = MlpCache::new(&v, B);
        critic_mse_backward(&mut v, &mut cache, &obs, &target, &mut [0.0; B], B, 0.5).0
    });
    assert!(rel_error("SAC2 value", &analytic, &numeric) < 1e-2);
}

#[test]
fn concat_rows_interleaves() {
    let mut out = vec![0.0; 6];
    concat_rows(&[1.0, 2.0, 3.0, 4.0], 2, &[9.0, 8.0], 1, 2, &mut out);
    assert_eq!(out, [1.0, 2.0, 9.0, 3.0, 4.0, 8.0]);
}

/// Actions of the categorical and DQN checks.
const N: usize = 3;

/// Small tanh networks with PyTorch's initialisation (SB3's 0.01 output gain would make the
/// logits, and so the gradient, nearly zero), and a batch of random transitions.
fn categorical_setup(rng: &mut LearnRng) -> (Mlp, Mlp, RolloutBatch) {
    let config = A2cConfig {
        net_arch: ARCH.to_vec(),
        ortho_init: false,
        ..A2cConfig::default()
    };
    let policy = policy_network(D, N, &config, rng).unwrap();
    let value = value_network(D, &config, rng).unwrap();
    let mut batch = RolloutBatch::with_capacity(B, D, 1);
    batch.observations = uniform(rng, B * D, 1.0);
    batch.actions = (0..B).map(|_| rng.random_range(0..N) as f32).collect();
    batch.advantages = uniform(rng, B, 1.0);
    batch.returns = uniform(rng, B, 2.0);
    batch.len = B;
    (policy, value, batch)
}

/// `-mean(A log pi(a|s)) - ent_coef * mean(H)` and its gradient, with `A` the return (plain
/// REINFORCE), at two entropy coefficients.
#[test]
fn reinforce_policy_gradient() {
    let mut rng = rng();
    let (mut policy, _, batch) = categorical_setup(&mut rng);
    for ent_coef in [0.0, 0.05] {
        let mut cache = MlpCache::new(&policy, B);
        let mut scratch = PgScratch::new(B, N);
        policy_gradient_backward(&mut policy, &mut cache, &batch, N, ent_coef, &mut scratch);
        let analytic = policy.grads().to_vec();
        let numeric = numeric_grad(&policy, |net| {
            let mut p = net.clone();
            let mut cache = MlpCache::new(&p, B);
            let mut scratch = PgScratch::new(B, N);
            policy_gradient_backward(&mut p, &mut cache, &batch, N, ent_coef, &mut scratch).loss
        });
        let err = rel_error(
            &format!("REINFORCE (ent_coef {ent_coef})"),
            &analytic,
            &numeric,
        );
        assert!(err < 1e-2, "REINFORCE gradient off by {err:.2e}");
    }
}

/// REINFORCE with baseline: the policy's gradient with `A = G - V(s)` (V held constant, as
/// the algorithm detaches it) and the baseline's gradient of `vf_coef * mean((G - V)^2)`.
#[test]
fn reinforce_with_baseline_gradient() {
    let mut rng = rng();
    let (mut policy, mut value, mut batch) = categorical_setup(&mut rng);
    let vf_coef = 0.5;
    let mut value_cache = MlpCache::new(&value, B);
    value_loss_backward(
        &mut value,
        &mut value_cache,
        &batch,
        None,
        vf_coef,
        &mut [0.0; B],
    );
    let baseline = value_cache.output()[..B].to_vec();
    for ((adv, g), v) in batch
        .advantages
        .iter_mut()
        .zip(&batch.returns)
        .zip(&baseline)
    {
        *adv = g - v;
    }
    let analytic_value = value.grads().to_vec();
    let numeric_value = numeric_grad(&value, |net| {
        let mut v = net.clone();
        let mut cache = MlpCache::new(&v, B);
        f64::from(vf_coef)
            * value_loss_backward(&mut v, &mut cache, &batch, None, vf_coef, &mut [0.0; B])
    });
    let err = rel_error("REINFORCE baseline", &analytic_value, &numeric_value);
    assert!(err < 1e-2, "baseline gradient off by {err:.2e}");

    let mut cache = MlpCache::new(&policy, B);
    let mut scratch = PgScratch::new(B, N);
    policy_gradient_backward(&mut policy, &mut cache, &batch, N, 0.01, &mut scratch);
    let analytic = policy.grads().to_vec();
    let numeric = numeric_grad(&policy, |net| {
        let mut p = net.clone();
        let mut cache = MlpCache::new(&p, B);
        let mut scratch = PgScratch::new(B, N);
        policy_gradient_backward(&mut p, &mut cache, &batch, N, 0.01, &mut scratch).loss
    });
    let err = rel_error("REINFORCE with baseline", &analytic, &numeric);
    assert!(
        err < 1e-2,
        "REINFORCE-with-baseline gradient off by {err:.2e}"
    );
}

/// A2C's loss `policy + ent_coef * entropy loss + vf_coef * value`, differentiated in both
/// networks' parameters at once.
#[test]
fn a2c_combined_loss_gradient() {
    let mut rng = rng();
    let (mut policy, mut value, batch) = categorical_setup(&mut rng);
    let (ent_coef, vf_coef) = (0.05, 0.5);
    let loss = |p: &mut Mlp, v: &mut Mlp| {
        let (mut pc, mut vc) = (MlpCache::new(p, B), MlpCache::new(v, B));
        let mut scratch = PgScratch::new(B, N);
        let l = a2c_loss_backward(
            p,
            v,
            &mut pc,
            &mut vc,
            &batch,
            N,
            ent_coef,
            vf_coef,
            &mut scratch,
            &mut [0.0; B],
        );
        let by_parts = l.pg.policy_loss - f64::from(ent_coef) * l.pg.entropy
            + f64::from(vf_coef) * l.value_loss;
        assert!((l.loss - by_parts).abs() < 1e-9, "{l:?}");
        l.loss
    };
    loss(&mut policy, &mut value);
    let mut analytic = policy.grads().to_vec();
    analytic.extend_from_slice(value.grads());
    let mut numeric = numeric_grad(&policy, |net| loss(&mut net.clone(), &mut value.clone()));
    numeric.extend(numeric_grad(&value, |net| {
        loss(&mut policy.clone(), &mut net.clone())
    }));
    let err = rel_error("A2C combined loss", &analytic, &numeric);
    assert!(err < 1e-2, "A2C loss gradient off by {err:.2e}");
}

/// Three steps against PyTorch's `torch.optim.RMSprop` formula (no momentum, not centred) by
/// hand in f64: `v = alpha v + (1 - alpha) g^2`, `p -= lr g / (sqrt(v) + eps)`.
#[test]
fn rmsprop_step_matches_pytorch() {
    let (lr, alpha, eps) = (0.01f64, 0.99f64, 1e-5f64);
    let config = RmspropConfig {
        learning_rate: lr as f32,
        alpha: alpha as f32,
        eps: eps as f32,
    };
    let mut opt = Rmsprop::new(3, config);
    let mut p = [1.0f32, -2.0, 0.5];
    let grads = [[0.5f32, -1.0, 0.0], [-0.25, 2.0, 1e-3], [0.1, 0.1, -0.3]];
    let (mut want, mut v) = ([1.0f64, -2.0, 0.5], [0.0f64; 3]);
    for g in &grads {
        opt.step(&mut p, g);
        for i in 0..3 {
            let g = f64::from(g[i]);
            v[i] = alpha * v[i] + (1.0 - alpha) * g * g;
            want[i] -= lr * g / (v[i].sqrt() + eps);
        }
        for i in 0..3 {
            assert!(
                (f64::from(p[i]) - want[i]).abs() < 1e-6,
                "param {i}: {} vs {}",
                p[i],
                want[i]
            );
        }
    }
    // Step 1 by hand for p[0]: v = 0.01 * 0.25, p = 1 - 0.01 * 0.5 / (0.05 + 1e-5).
    let first = 1.0 - 0.01 * 0.5 / (0.0025f64.sqrt() + 1e-5);
    let mut check = Rmsprop::new(1, config);
    let mut q = [1.0f32];
    check.step(&mut q, &[0.5]);
    assert!(
        (f64::from(q[0]) - first).abs() < 1e-7,
        "{} vs {first}",
        q[0]
    );
    assert_eq!(opt.steps(), 3);
}

/// DQN's loss `mean_i w_i huber(Q(s_i, a_i) - y_i)` on a Q network of `outputs` outputs, with
/// targets spread so that rows fall on both sides of the Huber threshold, and importance
/// weights in (0.1, 1] as prioritised replay gives them.
fn check_huber_td(precision: Precision, arch: &[usize], dueling: bool, tolerance: f64, test: &str) {
    let mut rng = rng();
    let outputs = N + usize::from(dueling);
    let net = Mlp::new(
        &dojo::algo::policy::sizes(D, arch, outputs),
        dojo::nn::Activation::Relu,
        dojo::nn::Activation::Identity,
        dojo::nn::Init::TorchDefault,
        &mut rng,
    )
    .unwrap();
    let Some(mut net) = in_precision(net, precision, test) else {
        return;
    };
    let obs = uniform(&mut rng, B * D, 1.0);
    let actions: Vec<f32> = (0..B).map(|_| rng.random_range(0..N) as f32).collect();
    let targets = uniform(&mut rng, B, 2.5);
    let weights: Vec<f32> = (0..B).map(|_| rng.random_range(0.1f32..=1.0)).collect();
    let loss = |net: &mut Mlp, scratch: &mut TdScratch| {
        let mut cache = MlpCache::new(net, B);
        huber_td_backward(
            net,
            &mut cache,
            &obs,
            &actions,
            &targets,
            &weights,
            dueling,
            (N, B),
            scratch,
        )
        .0
    };
    let mut scratch = TdScratch::new(B, N, dueling);
    loss(&mut net, &mut scratch);
    let (inside, outside) = scratch
        .td
        .iter()
        .partition::<Vec<f32>, _>(|d| d.abs() < 1.0);
    assert!(
        inside.len() >= 3 && outside.len() >= 3,
        "both branches of the Huber loss: {:?}",
        scratch.td
    );
    let analytic = net.grads().to_vec();
    let numeric = numeric_grad(&net.f32_copy(), |probe| {
        loss(&mut probe.clone(), &mut TdScratch::new(B, N, dueling))
    });
    let what = format!("Huber TD (dueling {dueling}, {precision})");
    let err = rel_error(&what, &analytic, &numeric);
    assert!(
        err < tolerance,
        "{what} gradient off by {err:.2e} > {tolerance:.2e}"
    );
}

#[test]
fn huber_td_gradient_with_importance_weights() {
    let test = "huber_td_gradient_with_importance_weights";
    check_huber_td(Precision::F32, &ARCH, false, 1e-2, test);
}

#[test]
fn huber_td_gradient_through_the_dueling_head() {
    let test = "huber_td_gradient_through_the_dueling_head";
    check_huber_td(Precision::F32, &ARCH, true, 1e-2, test);
}

/// bf16 products on the gradient's path: the forward and the weight and input gradients of
/// each of the two bf16 layers, P = 6 (as the critic regression).
#[test]
fn huber_td_gradient_in_bf16() {
    let tolerance = 1e-2 + 6.0 * BF16_PRODUCT;
    for dueling in [false, true] {
        let test = "huber_td_gradient_in_bf16";
        check_huber_td(Precision::Bf16, &BF16_ARCH, dueling, tolerance, test);
    }
}

/// The dueling combination and its gradient are each other's adjoint, and the folded network
/// the policy leaves with computes the same Q-values as the split head.
#[test]
fn the_dueling_head_folds_into_an_ordinary_last_layer() {
    let mut rng = rng();
    let net = Mlp::new(
        &dojo::algo::policy::sizes(D, &ARCH, N + 1),
        dojo::nn::Activation::Relu,
        dojo::nn::Activation::Identity,
        dojo::nn::Init::TorchDefault,
        &mut rng,
    )
    .unwrap();
    let obs = uniform(&mut rng, B * D, 1.0);
    let out = net.forward(&mut MlpCache::new(&net, B), &obs, B).to_vec();
    let mut q = vec![0.0; B * N];
    q_values(&out, N, true, B, &mut q);
    let folded = fold_dueling(&net, N).unwrap();
    assert_eq!(folded.out_features(), N);
    let mut cache = MlpCache::new(&folded, B);
    let direct = folded.forward(&mut cache, &obs, B);
    for (i, (a, b)) in q.iter().zip(direct).enumerate() {
        assert!(
            (a - b).abs() < 1e-5,
            "row {} action {}: {a} vs {b}",
            i / N,
            i % N
        );
    }
    // V + A - mean(A): the mean of each row's Q-values is V.
    for (row, q) in out.chunks(N + 1).zip(q.chunks(N)) {
        let mean = q.iter().sum::<f32>() / N as f32;
        assert!((mean - row[0]).abs() < 1e-5, "{mean} vs V = {}", row[0]);
    }
}
