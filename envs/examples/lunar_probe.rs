//! Probes dojo's `LunarLanderContinuous-v3` the same way `lunar_probe.py` probes Gymnasium's
//! Box2D lander, printing the same keys so the two outputs can be compared side by side.
//!
//! `cargo run --release -p dojo-envs --example lunar_probe -- [experiment ...]`
//!
//! Velocities are in m/s and rad/s (vx = s2 * 5, vy = s3 * 7.5, omega = s5 * 2.5), altitudes in
//! m above the touchdown height (s1 * H / 2). `constants` (Box2D's body masses) has no
//! counterpart here: dojo's bodies are not public.

use dojo_envs::{Env, EnvRng, Params, ResetOptions, make};
use rand::{RngExt, SeedableRng};

const W: f64 = 20.0;
const H: f64 = 400.0 / 30.0;
const FPS: f64 = 50.0;
const VX: f64 = 5.0;
const VY: f64 = 7.5;
const OM: f64 = 2.5;
const ALT: f64 = H / 2.0;
const XM: f64 = W / 2.0;

type Obs = Vec<f64>;

struct Probe {
    env: Box<dyn Env>,
}

impl Probe {
    fn reset(&mut self, seed: u64) -> Obs {
        let obs = self
            .env
            .reset(Some(seed), &ResetOptions::default())
            .expect("reset");
        obs.iter().map(|&x| f64::from(x)).collect()
    }

    fn step(&mut self, a: [f64; 2]) -> (Obs, f64, bool, bool) {
        let a = [a[0] as f32, a[1] as f32];
        let s = self.env.step(&a).expect("step");
        let obs = s.observation.iter().map(|&x| f64::from(x)).collect();
        (obs, s.reward, s.terminated, s.truncated)
    }
}

fn clip(x: f64) -> f64 {
    x.clamp(-1.0, 1.0)
}

fn shaping(s: &[f64]) -> f64 {
    -100.0 * (s[0] * s[0] + s[1] * s[1]).sqrt()
        - 100.0 * (s[2] * s[2] + s[3] * s[3]).sqrt()
        - 100.0 * s[4].abs()
        + 10.0 * s[6]
        + 10.0 * s[7]
}

fn fuel_of(prev: &[f64], s: &[f64], r: f64) -> f64 {
    -(r - (shaping(s) - shaping(prev)))
}

fn heuristic(s: &[f64]) -> [f64; 2] {
    let angle_targ = (s[0] * 0.5 + s[2]).clamp(-0.4, 0.4);
    let hover_targ = 0.55 * s[0].abs();
    let mut angle_todo = (angle_targ - s[4]) * 0.5 - s[5];
    let mut hover_todo = (hover_targ - s[1]) * 0.5 - s[3] * 0.5;
    if s[6] != 0.0 || s[7] != 0.0 {
        angle_todo = 0.0;
        hover_todo = -s[3] * 0.5;
    }
    [clip(hover_todo * 20.0 - 1.0), clip(-angle_todo * 20.0)]
}

fn attitude(s: &[f64], vx_target: f64, x_gain: f64) -> f64 {
    let angle_targ = (s[0] * x_gain + s[2] - vx_target / VX).clamp(-0.4, 0.4);
    let angle_todo = (angle_targ - s[4]) * 0.5 - s[5];
    clip(-angle_todo * 20.0)
}

fn descend(s: &[f64], v_touch: f64, vx_target: f64) -> [f64; 2] {
    let alt = s[1] * ALT;
    let vt = -(v_touch + 1.5 * (alt - 1.0).max(0.0)).min(6.0);
    let a0 = clip(40.0 * (vt / VY - s[3]) - 1.0);
    let gain = if vx_target != 0.0 { 0.0 } else { 0.5 };
    [a0, attitude(s, vx_target, gain)]
}

fn hover(s: &[f64], alt_target: f64) -> [f64; 2] {
    let a0 = clip(20.0 * (0.5 * (alt_target / ALT - s[1]) - 0.5 * s[3]) - 1.0);
    [a0, attitude(s, 0.0, 0.5)]
}

/// A standard normal draw (Box-Muller), as numpy's `normal` gives.
fn normal(rng: &mut EnvRng, mu: f64, sd: f64) -> f64 {
    let u1: f64 = rng.random_range(f64::EPSILON..1.0);
    let u2: f64 = rng.random_range(0.0..1.0);
    mu + sd * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

fn mean(xs: &[f64]) -> f64 {
    xs.iter().sum::<f64>() / xs.len() as f64
}

fn sd(xs: &[f64]) -> f64 {
    let m = mean(xs);
    (xs.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / xs.len() as f64).sqrt()
}

fn ok(xs: &[f64]) -> String {
    if xs.is_empty() {
        "nan".into()
    } else {
        format!("{:.3}", mean(xs))
    }
}

fn outcome(r: f64, term: bool, trunc: bool) -> char {
    if term && r == 100.0 {
        '+'
    } else if term && r == -100.0 {
        '-'
    } else if trunc {
        'T'
    } else {
        '?'
    }
}

fn count(outs: &[char], c: char) -> usize {
    outs.iter().filter(|&&o| o == c).count()
}

fn row(xs: &[f64], prec: usize) -> String {
    xs.iter()
        .map(|v| format!("{v:.prec$}"))
        .collect::<Vec<_>>()
        .join(" ")
}

fn exp_fuel(p: &mut Probe) {
    let actions = [
        (-1.0, 0.0),
        (0.0, 0.0),
        (1e-3, 0.0),
        (0.5, 0.0),
        (1.0, 0.0),
        (-1.0, 0.5),
        (-1.0, 0.501),
        (-1.0, 0.75),
        (-1.0, 1.0),
        (-1.0, -0.75),
        (1.0, 1.0),
    ];
    for (a0, a1) in actions {
        let s = p.reset(1);
        let (s2, r, ..) = p.step([a0, a1]);
        println!(
            "fuel action {a0:+.3} {a1:+.3} cost {:.4}",
            fuel_of(&s, &s2, r)
        );
    }
}

fn exp_impulse(p: &mut Probe) {
    let actions = [
        (1.0, 0.0),
        (1e-3, 0.0),
        (-1.0, 1.0),
        (-1.0, -1.0),
        (-1.0, 0.6),
    ];
    for (a0, a1) in actions {
        let (mut dvx, mut dvy, mut dom) = (vec![], vec![], vec![]);
        for seed in 0..200 {
            let mut s0 = p.reset(seed);
            for _ in 0..10 {
                s0 = p.step([-1.0, 0.0]).0;
            }
            let (s1, ..) = p.step([-1.0, 0.0]);
            let (s2, ..) = p.step([a0, a1]);
            let g = (s1[3] - s0[3]) * VY;
            dvx.push((s2[2] - s1[2]) * VX - (s1[2] - s0[2]) * VX);
            dvy.push((s2[3] - s1[3]) * VY - g);
            dom.push((s2[5] - s1[5]) * OM - (s1[5] - s0[5]) * OM);
        }
        println!(
            "impulse action {a0:+.0} {a1:+.1} dvx {:.4} sd {:.4} dvy {:.4} sd {:.4} dom {:.4} sd {:.4}",
            mean(&dvx),
            sd(&dvx),
            mean(&dvy),
            sd(&dvy),
            mean(&dom),
            sd(&dom)
        );
    }
    for k in 0..6 {
        let gs: Vec<f64> = (0..20)
            .map(|seed| {
                let mut s = p.reset(seed);
                for _ in 0..k {
                    s = p.step([-1.0, 0.0]).0;
                }
                let (s1, ..) = p.step([-1.0, 0.0]);
                (s1[3] - s[3]) * VY * FPS
            })
            .collect();
        println!("impulse gravity_accel_step {} {:.4}", k + 1, mean(&gs));
    }
}

fn exp_reset(p: &mut Probe) {
    let obs: Vec<Obs> = (0..500).map(|seed| p.reset(seed)).collect();
    let col = |k: usize| obs.iter().map(|o| o[k]).collect::<Vec<_>>();
    let means: Vec<f64> = (0..8).map(|k| mean(&col(k))).collect();
    let sds: Vec<f64> = (0..8).map(|k| sd(&col(k))).collect();
    let maxs: Vec<f64> = (0..8)
        .map(|k| col(k).iter().fold(0.0f64, |m, x| m.max(x.abs())))
        .collect();
    println!("reset mean {}", row(&means, 4));
    println!("reset sd {}", row(&sds, 4));
    println!("reset max_abs {}", row(&maxs, 4));
}

/// (obs, reward, terminated, truncated) for the reset and every step.
type Trace = Vec<(Obs, f64, bool, bool)>;

fn episode(p: &mut Probe, seed: u64, mut policy: impl FnMut(&[f64], usize) -> [f64; 2]) -> Trace {
    let mut s = p.reset(seed);
    let mut trace = vec![(s.clone(), 0.0, false, false)];
    for t in 0..2000 {
        let a = policy(&s, t);
        let (s2, r, term, trunc) = p.step(a);
        s = s2;
        trace.push((s.clone(), r, term, trunc));
        if term || trunc {
            break;
        }
    }
    trace
}

fn exp_hover(p: &mut Probe) {
    let n = 20;
    for alt in [1.0, 3.0] {
        let (mut rets, mut fuels, mut fires, mut lengths, mut alts) =
            (vec![], vec![], vec![], vec![], vec![]);
        let (mut ntrunc, mut nterm) = (0, 0);
        for seed in 0..n {
            let tr = episode(p, seed, |s, _| hover(s, alt));
            rets.push(tr.iter().map(|x| x.1).sum::<f64>());
            let f: Vec<f64> = (0..tr.len() - 1)
                .filter(|&i| !tr[i + 1].2)
                .map(|i| fuel_of(&tr[i].0, &tr[i + 1].0, tr[i + 1].1))
                .collect();
            fuels.push(mean(&f));
            fires.push(mean(
                &f.iter()
                    .map(|&x| f64::from(u8::from(x > 0.1)))
                    .collect::<Vec<_>>(),
            ));
            lengths.push((tr.len() - 1) as f64);
            let a: Vec<f64> = tr.iter().skip(200).map(|x| x.0[1] * ALT).collect();
            alts.push(mean(&a));
            let last = tr.last().expect("a trace has its reset");
            ntrunc += usize::from(last.3);
            nterm += usize::from(last.2);
        }
        println!(
            "hover alt {alt:.1} return {:.2} sd {:.2} per_step {:.4} fuel_per_step {:.4} main_fire_frac {:.3} \
             len {:.0} mean_alt {:.3} truncated {ntrunc}/{n} terminated {nterm}/{n}",
            mean(&rets),
            sd(&rets),
            mean(&rets) / mean(&lengths),
            mean(&fuels),
            mean(&fires),
            mean(&lengths),
            mean(&alts)
        );
    }
    let tr = episode(p, 0, |s, _| hover(s, 1.0));
    let (s, r, term, trunc) = tr.last().expect("a trace has its reset");
    println!(
        "timelimit steps {} terminated {} truncated {} last_reward {r:.4} last_obs {}",
        tr.len() - 1,
        if *term { "True" } else { "False" },
        if *trunc { "True" } else { "False" },
        row(s, 4)
    );
}

fn exp_heuristic(p: &mut Probe) {
    let n = 50;
    let (mut rets, mut lens, mut outs, mut first, mut both, mut toggles, mut after) =
        (vec![], vec![], vec![], vec![], vec![], vec![], vec![]);
    for seed in 0..n {
        let tr = episode(p, seed, |s, _| heuristic(s));
        rets.push(tr.iter().map(|x| x.1).sum::<f64>());
        lens.push((tr.len() - 1) as f64);
        let last = tr.last().expect("trace");
        outs.push(outcome(last.1, last.2, last.3));
        let c: Vec<(bool, bool)> = tr.iter().map(|x| (x.0[6] > 0.0, x.0[7] > 0.0)).collect();
        let f = c.iter().position(|x| x.0 || x.1);
        let b = c.iter().position(|x| x.0 && x.1);
        first.push(f.map_or(-1.0, |v| v as f64));
        both.push(b.map_or(-1.0, |v| v as f64));
        let mut t = 0;
        for i in 0..c.len() - 1 {
            t += usize::from(c[i].0 && !c[i + 1].0) + usize::from(c[i].1 && !c[i + 1].1);
        }
        toggles.push(t as f64);
        if let Some(f) = f {
            after.push((tr.len() - 1 - f) as f64);
        }
    }
    println!(
        "heuristic return {:.2} sd {:.2} len {:.1} land {} crash {} trunc {} of {n}",
        mean(&rets),
        sd(&rets),
        mean(&lens),
        count(&outs, '+'),
        count(&outs, '-'),
        count(&outs, 'T')
    );
    println!(
        "heuristic first_contact {:.1} both_contact {:.1} steps_first_contact_to_end {:.1} sd {:.1} leg_off_events {:.2}",
        mean(&first),
        mean(&both),
        mean(&after),
        sd(&after),
        mean(&toggles)
    );
}

type Post = fn(&[f64], &mut EnvRng) -> [f64; 2];

/// Heuristic down to both legs on the ground, then `post` for up to `n_post` steps.
fn settle(
    p: &mut Probe,
    seed: u64,
    post: Post,
    n_post: usize,
    rng: &mut EnvRng,
) -> Option<(usize, char, f64, f64, f64)> {
    let mut s = p.reset(seed);
    let mut landed = false;
    for _ in 0..1000 {
        let (s2, _, term, trunc) = p.step(heuristic(&s));
        s = s2;
        if term || trunc {
            return None;
        }
        if s[6] != 0.0 && s[7] != 0.0 {
            landed = true;
            break;
        }
    }
    if !landed {
        return None;
    }
    let x0 = s[0] * XM;
    let (mut offs, mut ret) = (0.0, 0.0);
    for t in 0..n_post {
        let prev = s.clone();
        let (s2, r, term, trunc) = p.step(post(&s, rng));
        s = s2;
        ret += r;
        offs += f64::from(u8::from(prev[6] != 0.0 && s[6] == 0.0))
            + f64::from(u8::from(prev[7] != 0.0 && s[7] == 0.0));
        if term || trunc {
            return Some((t + 1, outcome(r, term, trunc), offs, s[0] * XM - x0, ret));
        }
    }
    Some((n_post, 'T', offs, s[0] * XM - x0, ret))
}

fn posts() -> Vec<(&'static str, Post)> {
    vec![
        ("zero", |_, _| [0.0, 0.0]),
        ("off", |_, _| [-1.0, 0.0]),
        ("sac", |_, r| {
            [clip(normal(r, -0.5, 0.3)), clip(normal(r, 0.0, 0.3))]
        }),
        ("main_only", |_, r| [clip(normal(r, -0.5, 0.3)), 0.0]),
        ("side_only", |_, r| [-1.0, clip(normal(r, 0.0, 0.3))]),
        ("sac_wide", |_, r| {
            [clip(normal(r, -0.5, 0.5)), clip(normal(r, 0.0, 0.5))]
        }),
        ("sac_low", |_, r| {
            [clip(normal(r, -1.0, 0.3)), clip(normal(r, 0.0, 0.2))]
        }),
        ("side_always", |_, r| {
            [
                -1.0,
                if r.random_range(0.0..1.0) < 0.5 {
                    0.75
                } else {
                    -0.75
                },
            ]
        }),
    ]
}

fn exp_sleep(p: &mut Probe) {
    let (n, n_post) = (40, 500);
    for (name, post) in posts() {
        let mut rng = EnvRng::seed_from_u64(123);
        let res: Vec<_> = (0..n)
            .filter_map(|seed| settle(p, seed, post, n_post, &mut rng))
            .collect();
        let m = res.len() as f64;
        let plus: Vec<&(usize, char, f64, f64, f64)> = res.iter().filter(|x| x.1 == '+').collect();
        let within = |k: usize| plus.iter().filter(|x| x.0 <= k).count() as f64 / m;
        let mut st: Vec<f64> = plus.iter().map(|x| x.0 as f64).collect();
        st.sort_by(f64::total_cmp);
        let median = if st.is_empty() {
            "nan".to_owned()
        } else if st.len() % 2 == 1 {
            format!("{:.0}", st[st.len() / 2])
        } else {
            format!("{:.0}", 0.5 * (st[st.len() / 2 - 1] + st[st.len() / 2]))
        };
        let outs: Vec<char> = res.iter().map(|x| x.1).collect();
        println!(
            "sleep {name} n {} plus {:.3} minus {:.3} open {:.3} within25 {:.3} within50 {:.3} within100 {:.3} \
             within300 {:.3} median_plus {median} mean_plus {} leg_off {:.2} drift_m {:.3} ret {:.2}",
            res.len(),
            count(&outs, '+') as f64 / m,
            count(&outs, '-') as f64 / m,
            count(&outs, 'T') as f64 / m,
            within(25),
            within(50),
            within(100),
            within(300),
            if st.is_empty() {
                "nan".to_owned()
            } else {
                format!("{:.1}", mean(&st))
            },
            mean(&res.iter().map(|x| x.2).collect::<Vec<_>>()),
            mean(&res.iter().map(|x| x.3.abs()).collect::<Vec<_>>()),
            mean(&res.iter().map(|x| x.4).collect::<Vec<_>>()),
        );
    }
}

fn exp_touchdown(p: &mut Probe) {
    let n = 20;
    for vx in [0.0, 1.0] {
        for v in [0.5, 1.0, 2.0, 3.0, 4.0, 5.0] {
            let (mut outs, mut vys, mut vxs, mut steps, mut offs, mut bounce, mut slide, mut rest) = (
                vec![],
                vec![],
                vec![],
                vec![],
                vec![],
                vec![],
                vec![],
                vec![],
            );
            let mut early = 0;
            for seed in 0..n {
                let mut s = p.reset(seed);
                let mut done = false;
                for _ in 0..1000 {
                    let (s2, _, term, trunc) = p.step(descend(&s, v, vx));
                    s = s2;
                    if term || trunc {
                        done = true;
                        break;
                    }
                    if s[6] != 0.0 || s[7] != 0.0 {
                        break;
                    }
                }
                if done {
                    early += 1;
                    continue;
                }
                vys.push(s[3] * VY);
                vxs.push(s[2] * VX);
                let (y0, x0) = (s[1], s[0] * XM);
                let (mut maxy, mut off, mut t) = (s[1], 0.0, 0.0);
                let mut prev = s.clone();
                let (r, term, trunc) = loop {
                    t += 1.0;
                    let (s2, r, term, trunc) = p.step([0.0, 0.0]);
                    s = s2;
                    maxy = maxy.max(s[1]);
                    off += f64::from(u8::from(prev[6] != 0.0 && s[6] == 0.0))
                        + f64::from(u8::from(prev[7] != 0.0 && s[7] == 0.0));
                    prev = s.clone();
                    if term || trunc {
                        break (r, term, trunc);
                    }
                };
                let o = outcome(r, term, trunc);
                outs.push(o);
                steps.push(t);
                offs.push(off);
                bounce.push((maxy - y0) * ALT);
                slide.push(s[0] * XM - x0);
                if o == '+' {
                    rest.push(s[1] * ALT);
                }
            }
            println!(
                "touchdown vx {vx:.1} v {v:.1} vy_at_contact {} vx_at_contact {} land {} crash {} trunc {} early {early} \
                 steps_to_end {} leg_off {} bounce_m {} slide_m {} rest_alt_m {}",
                ok(&vys),
                ok(&vxs),
                count(&outs, '+'),
                count(&outs, '-'),
                count(&outs, 'T'),
                ok(&steps),
                ok(&offs),
                ok(&bounce),
                ok(&slide),
                ok(&rest)
            );
        }
    }
}

fn exp_random(p: &mut Probe) {
    let n = 200;
    let mut rng = EnvRng::seed_from_u64(7);
    let space = p.env.spec().observation_space.clone();
    let (mut mins, mut maxs, mut outside) = ([1e9f64; 8], [-1e9f64; 8], [0.0f64; 8]);
    let (mut rets, mut lens, mut outs) = (vec![], vec![], vec![]);
    let mut total = 0.0;
    for seed in 0..n {
        let tr = episode(p, seed, |_, _| {
            [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)]
        });
        for (s, ..) in &tr {
            for k in 0..8 {
                mins[k] = mins[k].min(s[k]);
                maxs[k] = maxs[k].max(s[k]);
                // dojo clips to the bounds, so count values sitting on them
                if k < 6 && (s[k] <= f64::from(space.low[k]) || s[k] >= f64::from(space.high[k])) {
                    outside[k] += 1.0;
                }
            }
        }
        total += tr.len() as f64;
        rets.push(tr.iter().map(|x| x.1).sum::<f64>());
        lens.push((tr.len() - 1) as f64);
        let last = tr.last().expect("trace");
        outs.push(outcome(last.1, last.2, last.3));
    }
    println!(
        "random return {:.2} sd {:.2} len {:.1} land {} crash {} trunc {} of {n}",
        mean(&rets),
        sd(&rets),
        mean(&lens),
        count(&outs, '+'),
        count(&outs, '-'),
        count(&outs, 'T')
    );
    println!("random obs_min {}", row(&mins, 3));
    println!("random obs_max {}", row(&maxs, 3));
    let frac: Vec<f64> = outside.iter().map(|v| v / total).collect();
    println!("random outside_frac {}", row(&frac, 5));
}

fn noisy_descent(s: &[f64], rng: &mut EnvRng, mu: f64, sdv: f64) -> [f64; 2] {
    let base = hover(s, 0.0);
    [
        clip(base[0] + normal(rng, mu, sdv)),
        clip(base[1] * 0.5 + normal(rng, 0.0, sdv)),
    ]
}

fn exp_noisy(p: &mut Probe) {
    let n = 40;
    for (mu, sdv) in [(0.0, 0.3), (0.0, 0.6), (-0.3, 0.6)] {
        let mut rng = EnvRng::seed_from_u64(11);
        let (mut outs, mut lens, mut rets) = (vec![], vec![], vec![]);
        for seed in 0..n {
            let mut s = p.reset(seed);
            let (mut ret, mut t) = (0.0, 0);
            let (mut r, mut term, mut trunc) = (0.0, false, false);
            while t < 1000 {
                t += 1;
                let a = if t < 250 {
                    hover(&s, 1.0)
                } else {
                    noisy_descent(&s, &mut rng, mu, sdv)
                };
                (s, r, term, trunc) = p.step(a);
                ret += r;
                if term || trunc {
                    break;
                }
            }
            outs.push(outcome(r, term, trunc));
            lens.push(f64::from(t));
            rets.push(ret);
        }
        println!(
            "noisy mu {mu:.1} sd {sdv:.1} land {} crash {} trunc {} of {n} len {:.0} return {:.2}",
            count(&outs, '+'),
            count(&outs, '-'),
            count(&outs, 'T'),
            mean(&lens),
            mean(&rets)
        );
    }
}

const AFTER: [usize; 7] = [1, 2, 3, 5, 8, 12, 20];

/// Landed (heuristic to both legs, then `wait` quiet steps), one engine pulse, then quiet.
fn exp_pulse(p: &mut Probe) {
    let (n, wait) = (20, 22);
    let pulses = [
        ("none", [0.0, 0.0]),
        ("main_half", [1e-3, 0.0]),
        ("main_full", [1.0, 0.0]),
        ("side_r", [-1.0, 0.75]),
        ("side_l_full", [-1.0, -1.0]),
    ];
    for (name, a) in pulses {
        let (mut ends, mut outs, mut offs) = (vec![], vec![], vec![]);
        let mut vel: Vec<Vec<[f64; 3]>> = vec![vec![]; AFTER.len()];
        for seed in 0..n {
            let mut s = p.reset(seed);
            let mut ok = false;
            for _ in 0..1000 {
                let (s2, _, term, trunc) = p.step(heuristic(&s));
                s = s2;
                if term || trunc {
                    break;
                }
                if s[6] != 0.0 && s[7] != 0.0 {
                    ok = true;
                    break;
                }
            }
            for _ in 0..wait {
                if !ok {
                    break;
                }
                let (s2, _, term, trunc) = p.step([0.0, 0.0]);
                s = s2;
                ok = !(term || trunc);
            }
            if !ok {
                continue;
            }
            let mut off = 0.0;
            let (mut s, mut r, mut term, mut trunc) = p.step(a);
            let mut t = 1;
            while !(term || trunc) && t < 300 {
                if let Some(k) = AFTER.iter().position(|&x| x == t) {
                    vel[k].push([(s[2] * VX).abs(), (s[3] * VY).abs(), (s[5] * OM).abs()]);
                }
                let prev = s.clone();
                (s, r, term, trunc) = p.step([0.0, 0.0]);
                off += f64::from(u8::from(prev[6] != 0.0 && s[6] == 0.0))
                    + f64::from(u8::from(prev[7] != 0.0 && s[7] == 0.0));
                t += 1;
            }
            ends.push(t as f64);
            outs.push(outcome(r, term, trunc));
            offs.push(off);
        }
        let v: Vec<String> = AFTER
            .iter()
            .zip(&vel)
            .map(|(k, xs)| {
                if xs.is_empty() {
                    format!("t{k} -")
                } else {
                    let c = |i: usize| 1000.0 * mean(&xs.iter().map(|x| x[i]).collect::<Vec<_>>());
                    format!("t{k} {:.1}/{:.1}/{:.1}", c(0), c(1), c(2))
                }
            })
            .collect();
        println!(
            "pulse {name} n {} plus {} steps_to_end {:.1} sd {:.1} leg_off {:.2} |vx|/|vy|/|w|_mm_s {}",
            ends.len(),
            count(&outs, '+'),
            mean(&ends),
            sd(&ends),
            mean(&offs),
            v.join(" ")
        );
    }
}

/// Where the heuristic's landed lander comes to rest.
fn exp_rest(p: &mut Probe) {
    let (mut alts, mut angs, mut xs) = (vec![], vec![], vec![]);
    for seed in 0..30 {
        let tr = episode(p, seed, |s, _| heuristic(s));
        let (s, r, term, _) = tr.last().expect("trace");
        if *term && *r == 100.0 {
            alts.push(s[1] * ALT);
            angs.push(s[4]);
            xs.push(s[0] * XM);
        }
    }
    println!(
        "rest n {} alt_m {:.4} sd {:.4} angle {:.4} sd {:.4} x_m {:.3}",
        alts.len(),
        mean(&alts),
        sd(&alts),
        mean(&angs),
        sd(&angs),
        mean(&xs)
    );
}

/// One heuristic landing of seed 0, then quiet steps (for LUNAR_DEBUG traces).
fn exp_trace(p: &mut Probe) {
    let tr = episode(p, 0, |s, _| heuristic(s));
    let (s, r, ..) = tr.last().expect("trace");
    println!(
        "trace steps {} last_reward {r} obs {}",
        tr.len() - 1,
        row(s, 4)
    );
}

/// Hover still at a height, then cut the engines: outcome by impact speed, upright, no drift.
fn exp_drop(p: &mut Probe) {
    let n = 20;
    for h in [0.8, 0.85, 0.9, 0.95, 1.0, 1.05, 1.1, 1.2] {
        let (mut outs, mut vys, mut vxs, mut angles, mut mins) =
            (vec![], vec![], vec![], vec![], vec![]);
        let mut early = 0;
        for seed in 0..n {
            let mut s = p.reset(seed);
            let mut done = false;
            for _ in 0..300 {
                let (s2, _, term, trunc) = p.step(hover(&s, h));
                s = s2;
                if term || trunc {
                    done = true;
                    break;
                }
            }
            if done || s[6] != 0.0 || s[7] != 0.0 {
                early += 1;
                continue;
            }
            vxs.push((s[2] * VX).abs());
            angles.push(s[4].abs());
            let (mut vy, mut low) = (None, s[1]);
            let (mut r, mut term, mut trunc) = (0.0, false, false);
            for _ in 0..600 {
                let (s2, r2, term2, trunc2) = p.step([-1.0, 0.0]);
                (s, r, term, trunc) = (s2, r2, term2, trunc2);
                if vy.is_none() && (s[6] != 0.0 || s[7] != 0.0) {
                    vy = Some(s[3] * VY);
                }
                low = low.min(s[1]);
                if term || trunc {
                    break;
                }
            }
            if let Some(v) = vy {
                vys.push(v);
            }
            mins.push(low * ALT);
            outs.push(outcome(r, term, trunc));
        }
        let other = outs.len() - count(&outs, '+') - count(&outs, '-');
        println!(
            "drop h {h:.2} vy_at_contact {} land {} crash {} other {other} early {early} |vx|_at_cut {} \
             |angle|_at_cut {} min_alt_m {}",
            ok(&vys),
            count(&outs, '+'),
            count(&outs, '-'),
            ok(&vxs),
            ok(&angles),
            ok(&mins)
        );
    }
}

/// One drop of `exp_drop` step by step (`DROP_H`, `DROP_SEED` in the environment).
fn exp_droptrace(p: &mut Probe) {
    let var = |name: &str, default: f64| {
        std::env::var(name)
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(default)
    };
    let (h, seed, tilt) = (
        var("DROP_H", 0.95),
        var("DROP_SEED", 0.0) as u64,
        var("DROP_TILT", 0.0),
    );
    let mut s = p.reset(seed);
    for t in 0..300 {
        let mut a = hover(&s, h);
        if tilt != 0.0 && t >= 270 {
            a[1] = clip(-((tilt - s[4]) * 0.5 - s[5]) * 20.0);
        }
        s = p.step(a).0;
    }
    for t in 0..60 {
        let (s2, r, term, trunc) = p.step([-1.0, 0.0]);
        s = s2;
        println!(
            "{t:3} alt {:7.4} vy {:7.3} ang {:7.4} w {:7.3} legs {}{} r {r:.1}",
            s[1] * ALT,
            s[3] * VY,
            s[4],
            s[5] * OM,
            s[6],
            s[7]
        );
        if term || trunc {
            break;
        }
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut p = Probe {
        env: make("LunarLanderContinuous-v3", &Params::new())?,
    };
    let all = [
        "fuel",
        "impulse",
        "reset",
        "hover",
        "heuristic",
        "sleep",
        "touchdown",
        "random",
        "noisy",
        "pulse",
        "rest",
        "drop",
    ];
    let args: Vec<String> = std::env::args().skip(1).collect();
    let names: Vec<&str> = if args.is_empty() {
        all.to_vec()
    } else {
        args.iter().map(String::as_str).collect()
    };
    for name in names {
        match name {
            "fuel" => exp_fuel(&mut p),
            "impulse" => exp_impulse(&mut p),
            "reset" => exp_reset(&mut p),
            "hover" => exp_hover(&mut p),
            "heuristic" => exp_heuristic(&mut p),
            "sleep" => exp_sleep(&mut p),
            "touchdown" => exp_touchdown(&mut p),
            "random" => exp_random(&mut p),
            "noisy" => exp_noisy(&mut p),
            "pulse" => exp_pulse(&mut p),
            "rest" => exp_rest(&mut p),
            "drop" => exp_drop(&mut p),
            "droptrace" => exp_droptrace(&mut p),
            "trace" => exp_trace(&mut p),
            "constants" => println!("constants (Box2D only)"),
            other => return Err(format!("unknown experiment {other}").into()),
        }
    }
    Ok(())
}
