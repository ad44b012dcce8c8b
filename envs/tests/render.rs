//! Frames: each environment's picture follows its state, and drawing never changes a trajectory.

use dojo_envs::{ENVS, Frame, Geometry, ParamValue, Params, ResetOptions, make, make_vec};
use rand::{RngExt, SeedableRng};

fn params(pairs: &[(&str, ParamValue)]) -> Params {
    pairs
        .iter()
        .map(|(k, v)| ((*k).to_owned(), v.clone()))
        .collect()
}

fn line(frame: &Frame, name: &str) -> ([f32; 2], [f32; 2], f32) {
    match frame.find(name).map(|s| &s.geometry) {
        Some(&Geometry::Line { from, to, width }) => (from, to, width),
        other => panic!("{name} is not a line: {other:?} in {frame:?}"),
    }
}

fn circle(frame: &Frame, name: &str) -> [f32; 2] {
    match frame.find(name).map(|s| &s.geometry) {
        Some(&Geometry::Circle { center, .. }) => center,
        other => panic!("{name} is not a circle: {other:?}"),
    }
}

fn polygon<'a>(frame: &'a Frame, name: &str) -> &'a [[f32; 2]] {
    match frame.find(name).map(|s| &s.geometry) {
        Some(Geometry::Polygon(points)) => points,
        other => panic!("{name} is not a polygon: {other:?}"),
    }
}

fn close(a: [f32; 2], b: [f32; 2], tol: f32) -> bool {
    (a[0] - b[0]).abs() <= tol && (a[1] - b[1]).abs() <= tol
}

fn random_action(rng: &mut rand_pcg::Pcg64Mcg, dim: usize) -> Vec<f32> {
    (0..dim).map(|_| rng.random_range(-1.0f32..1.0)).collect()
}

#[test]
fn pendulum_rod_ends_where_the_observed_angle_and_length_put_it() {
    let l = 1.5f32;
    let mut env = make("Pendulum-v1", &params(&[("l", f64::from(l).into())])).unwrap();
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(3);
    env.reset(Some(11), &ResetOptions::default()).unwrap();
    let mut checked = 0;
    for step in 0..60 {
        let obs = env.observation().to_vec();
        let (cos, sin) = (obs[0], obs[1]);
        let frame = env.frame();
        let (pivot, end, _) = line(&frame, "rod");
        assert!(close(pivot, [0.0, 0.0], 1e-5), "pivot {pivot:?}");
        // theta = 0 is upright and counter-clockwise positive: the end is l (-sin, cos).
        let expected = [-l * sin, l * cos];
        assert!(
            close(end, expected, 1e-4),
            "step {step}: rod end {end:?}, observation says {expected:?}"
        );
        assert!(close(circle(&frame, "pivot"), [0.0, 0.0], 1e-6));
        checked += 1;
        env.step(&random_action(&mut rng, 1)).unwrap();
    }
    assert_eq!(checked, 60);
    // A state given explicitly: a quarter turn counter-clockwise points the rod to -x.
    env.reset(
        None,
        &ResetOptions::with_state([std::f64::consts::FRAC_PI_2, 0.0]),
    )
    .unwrap();
    let (_, end, _) = line(&env.frame(), "rod");
    assert!(close(end, [-l, 0.0], 1e-5), "{end:?}");
}

#[test]
fn cartpole_cart_and_pole_follow_the_observation() {
    let mut env = make("CartPole-v1", &Params::new()).unwrap();
    // A push one way for a while moves the cart and tips the pole noticeably.
    env.reset(None, &ResetOptions::with_state([0.3, 0.0, 0.05, 0.0]))
        .unwrap();
    let mut moved = 0.0f32;
    for step in 0..25 {
        let obs = env.observation().to_vec();
        let (x, theta) = (obs[0], obs[2]);
        let frame = env.frame();
        let cart = dojo_envs::render::mean_point(polygon(&frame, "cart"));
        assert!(
            (cart[0] - x).abs() < 1e-5,
            "step {step}: cart {cart:?}, x {x}"
        );
        let (base, end, _) = line(&frame, "pole");
        assert!(close(base, cart, 1e-5), "pole hinged at the cart's centre");
        // Gymnasium's theta is clockwise: positive leans toward +x.
        let drawn = (end[0] - base[0]).atan2(end[1] - base[1]);
        assert!(
            (drawn - theta).abs() < 1e-4,
            "step {step}: pole at {drawn}, theta {theta}"
        );
        let length = ((end[0] - base[0]).powi(2) + (end[1] - base[1]).powi(2)).sqrt();
        assert!(
            (length - 1.0).abs() < 1e-4,
            "twice the half-length 0.5: {length}"
        );
        moved = moved.max((x - 0.3).abs());
        if env.step(&[1.0]).unwrap().done() {
            break;
        }
    }
    assert!(moved > 0.05, "the cart hardly moved: {moved}");
}

#[test]
fn lunar_lander_hull_moves_with_the_body() {
    use dojo_envs::lunar_lander::{H, SCALE, W};
    let mut env = make("LunarLanderContinuous-v3", &Params::new()).unwrap();
    env.reset(Some(5), &ResetOptions::default()).unwrap();
    // Gymnasium's scaled state: x = (px - W/2) / (W/2), y = (py - (H/4 + 18/SCALE)) / (H/2).
    let position = |obs: &[f32]| {
        [
            obs[0] * W / 2.0 + W / 2.0,
            obs[1] * H / 2.0 + H / 4.0 + 18.0 / SCALE,
        ]
    };
    // The outline's corner mean is 14/6 px above the body origin; allow for it turned.
    let tol = 14.0 / 6.0 / SCALE + 1e-3;
    let first = env.frame();
    let p0 = position(env.observation());
    let c0 = dojo_envs::render::mean_point(polygon(&first, "hull"));
    assert!(close(c0, p0, tol), "hull at {c0:?}, observation {p0:?}");
    assert!(first.find("main_flame").is_none() && first.find("side_flame").is_none());
    // Main engine full, left-pushing side engine: both flames show.
    env.step(&[1.0, -1.0]).unwrap();
    let firing = env.frame();
    assert!(firing.find("main_flame").is_some() && firing.find("side_flame").is_some());
    let flame = dojo_envs::render::mean_point(polygon(&firing, "side_flame"));
    let hull = dojo_envs::render::mean_point(polygon(&firing, "hull"));
    assert!(flame[0] > hull[0], "a1 < 0 fires the right-hand engine");
    // Falling with the engines off for a second moves the lander down by a body length or so.
    for _ in 0..50 {
        env.step(&[-1.0, 0.0]).unwrap();
    }
    let later = env.frame();
    assert!(later.find("main_flame").is_none());
    let p1 = position(env.observation());
    let c1 = dojo_envs::render::mean_point(polygon(&later, "hull"));
    assert!(close(c1, p1, tol), "hull at {c1:?}, observation {p1:?}");
    assert!(p0[1] - p1[1] > 0.5, "fell from {p0:?} to {p1:?}");
    let moved = [c1[0] - c0[0], c1[1] - c0[1]];
    let observed = [p1[0] - p0[0], p1[1] - p0[1]];
    assert!(
        close(moved, observed, 2.0 * tol),
        "{moved:?} vs {observed:?}"
    );
    // Terrain from the chunk edges, closed along y = 0, and two legs and flags.
    let terrain = polygon(&later, "terrain");
    assert_eq!(terrain.len(), 11 + 2);
    assert_eq!((terrain[0], terrain[12]), ([0.0, 0.0], [W, 0.0]));
    assert_eq!(later.find_all("flag").count(), 2);
    // At the start the hull is level: the left leg left of it, the right one right, both lower.
    let left = dojo_envs::render::mean_point(polygon(&first, "left_leg"));
    let right = dojo_envs::render::mean_point(polygon(&first, "right_leg"));
    assert!(
        left[0] < c0[0] && c0[0] < right[0],
        "{left:?} {c0:?} {right:?}"
    );
    assert!(
        left[1] < c0[1] && right[1] < c0[1],
        "{left:?} {c0:?} {right:?}"
    );
    assert_eq!((later.view.x_max, later.view.y_max), (W, H));
}

#[test]
fn fetch_reach_gripper_is_at_the_achieved_goal_in_both_views() {
    let mut env = make("FetchReach-v4", &Params::new()).unwrap();
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(9);
    env.reset(Some(2), &ResetOptions::default()).unwrap();
    let mut grips = Vec::new();
    for step in 0..10 {
        let obs = env.observation().to_vec();
        let frame = env.frame();
        let side = circle(&frame, "gripper_side");
        let top = circle(&frame, "gripper_top");
        assert!(
            close(side, [obs[0], obs[2]], 1e-6),
            "step {step}: {side:?} {obs:?}"
        );
        // The top view is the same x, y projection shifted right; shifts are constants.
        let goal_side = circle(&frame, "goal_side");
        let goal_top = circle(&frame, "goal_top");
        assert!(close(goal_side, [obs[13], obs[15]], 1e-6));
        let shift = [top[0] - obs[0], top[1] - obs[1]];
        let goal_shift = [goal_top[0] - obs[13], goal_top[1] - obs[14]];
        assert!(close(shift, goal_shift, 1e-5), "{shift:?} {goal_shift:?}");
        assert!(shift[0] > 1.0, "top view beside the side view");
        // Seven links from the shoulder to the grip site, the last ending at the gripper.
        let links: Vec<_> = frame.find_all("link_side").collect();
        assert_eq!(links.len(), 7);
        match links[6].geometry {
            Geometry::Line { to, .. } => assert!(close(to, side, 1e-6)),
            ref g => panic!("{g:?}"),
        }
        grips.push(side);
        env.step(&random_action(&mut rng, 4)).unwrap();
    }
    assert!(
        grips.windows(2).any(|w| !close(w[0], w[1], 1e-3)),
        "the arm never moved"
    );
}

/// Runs one seeded episode with random actions, drawing every step or not at all.
fn episode(id: &str, draw: bool) -> (Vec<Vec<f32>>, Vec<f64>, usize) {
    let mut env = make(id, &Params::new()).unwrap();
    let space = env.spec().action_space.clone();
    let mut action = vec![0.0; space.dim()];
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(17);
    let mut observations = vec![
        env.reset(Some(4), &ResetOptions::default())
            .unwrap()
            .to_vec(),
    ];
    let mut rewards = Vec::new();
    let mut shapes = 0;
    for _ in 0..1000 {
        if draw {
            shapes += env.frame().shapes.len();
        }
        space.sample(&mut rng, &mut action);
        let step = env.step(&action).unwrap();
        observations.push(step.observation.to_vec());
        rewards.push(step.reward);
        if step.done() {
            break;
        }
    }
    (observations, rewards, shapes)
}

#[test]
fn drawing_every_step_leaves_the_trajectory_bit_identical() {
    for id in ENVS.iter().map(|e| e.id) {
        let (obs, rewards, none) = episode(id, false);
        let (obs_drawn, rewards_drawn, shapes) = episode(id, true);
        assert_eq!(none, 0);
        assert!(shapes >= rewards.len(), "{id}: frames had {shapes} shapes");
        let bits = |v: &[Vec<f32>]| -> Vec<Vec<u32>> {
            v.iter()
                .map(|o| o.iter().map(|x| x.to_bits()).collect())
                .collect()
        };
        assert_eq!(bits(&obs), bits(&obs_drawn), "{id}: observations");
        let rbits = |v: &[f64]| -> Vec<u64> { v.iter().map(|x| x.to_bits()).collect() };
        assert_eq!(rbits(&rewards), rbits(&rewards_drawn), "{id}: rewards");
        assert!(rewards.len() > 10, "{id}: a real episode");
    }
}

/// Every shape lies in the view over the first steps of an episode. LunarLander starts with its
/// hull a little above the top edge (as in Gymnasium), so it is allowed a tenth of the view.
#[test]
fn every_frame_is_inside_a_sensible_view() {
    for id in ENVS.iter().map(|e| e.id) {
        let mut env = make(id, &Params::new()).unwrap();
        let space = env.spec().action_space.clone();
        let mut action = vec![0.0; space.dim()];
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(21);
        env.reset(Some(1), &ResetOptions::default()).unwrap();
        let margin = if id.starts_with("LunarLander") {
            0.1
        } else {
            0.0
        };
        for step in 0..30 {
            let frame = env.frame();
            let v = frame.view;
            assert!(v.x_max > v.x_min && v.y_max > v.y_min, "{id}: {v:?}");
            assert!(frame.dt > 0.0 && frame.dt < 1.0, "{id}: dt {}", frame.dt);
            assert!(!frame.shapes.is_empty(), "{id}");
            let mx = margin * (v.x_max - v.x_min) + 1e-4;
            let my = margin * (v.y_max - v.y_min) + 1e-4;
            let inside = |p: &[f32; 2]| {
                p[0] >= v.x_min - mx
                    && p[0] <= v.x_max + mx
                    && p[1] >= v.y_min - my
                    && p[1] <= v.y_max + my
            };
            for shape in &frame.shapes {
                let ok = match &shape.geometry {
                    Geometry::Polygon(points) => points.len() >= 3 && points.iter().all(inside),
                    Geometry::Circle { center, radius } => inside(center) && *radius > 0.0,
                    Geometry::Line { from, to, width } => {
                        inside(from) && inside(to) && *width > 0.0
                    }
                };
                assert!(
                    ok,
                    "{id} step {step}: {} outside {v:?}: {shape:?}",
                    shape.name
                );
            }
            space.sample(&mut rng, &mut action);
            if env.step(&action).unwrap().done() {
                break;
            }
        }
    }
}

#[test]
fn a_vectorised_env_draws_each_copy_and_refuses_a_missing_one() {
    let mut env = make_vec("Pendulum-v1", &Params::new(), 3).unwrap();
    env.reset(Some(8)).unwrap();
    let obs = env.observations().to_vec();
    for i in 0..3 {
        let (_, end, _) = line(&env.frame(i).unwrap(), "rod");
        let (cos, sin) = (obs[3 * i], obs[3 * i + 1]);
        assert!(close(end, [-sin, cos], 1e-4), "copy {i}: {end:?}");
    }
    let err = env.frame(3).unwrap_err().to_string();
    assert!(err.contains("copy 3") && err.contains("3"), "{err}");
}
