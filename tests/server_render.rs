//! RenderEpisode end to end: a real server plays episodes of a trained job (and of a job with no
//! policy yet), returns frames or a GIF, and refuses bad fields by name.

mod server_common;

use std::time::{Duration, Instant};

use dojo::server::pb::{self, shape::Geometry};
use server_common::*;
use tonic::Code;

fn request(job_id: &str, seed: u64) -> pb::RenderEpisodeRequest {
    pb::RenderEpisodeRequest {
        job_id: job_id.into(),
        seed,
        ..Default::default()
    }
}

/// The rod's end of a Pendulum frame.
fn rod_end(frame: &pb::Frame) -> (f32, f32) {
    let rod = frame
        .shapes
        .iter()
        .find(|s| s.name == "rod")
        .expect("a rod");
    match &rod.geometry {
        Some(Geometry::Line(l)) => (l.x1, l.y1),
        other => panic!("rod is {other:?}"),
    }
}

/// Decodes a GIF into full composed RGBA images (each image only holds what changed).
fn decode_gif(bytes: &[u8]) -> (u16, u16, Vec<Vec<u8>>) {
    let mut options = gif::DecodeOptions::new();
    options.set_color_output(gif::ColorOutput::RGBA);
    let mut decoder = options.read_info(bytes).expect("a GIF");
    let (w, h) = (decoder.width(), decoder.height());
    let mut canvas = vec![0u8; w as usize * h as usize * 4];
    let mut images = Vec::new();
    while let Some(f) = decoder.read_next_frame().expect("a frame") {
        for y in 0..f.height as usize {
            for x in 0..f.width as usize {
                let src = &f.buffer[(y * f.width as usize + x) * 4..][..4];
                let at = ((f.top as usize + y) * w as usize + f.left as usize + x) * 4;
                canvas[at..at + 4].copy_from_slice(src);
            }
        }
        images.push(canvas.clone());
    }
    (w, h, images)
}

/// Variance of the images' grey levels: 0 for a blank one.
fn variance(rgba: &[u8]) -> f64 {
    let grey: Vec<f64> = rgba
        .chunks_exact(4)
        .map(|p| f64::from(p[0]) + f64::from(p[1]) + f64::from(p[2]))
        .collect();
    let mean = grey.iter().sum::<f64>() / grey.len() as f64;
    grey.iter().map(|g| (g - mean).powi(2)).sum::<f64>() / grey.len() as f64
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn render_episode_plays_a_trained_policy_and_a_random_one() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(dir.path(), &["--max-jobs", "1"]);
    let mut c = server.client().await;
    let id = start(&mut c, sac_pendulum(1000)).await;
    wait_for(&mut c, &id, Duration::from_secs(120), |j| {
        is(j, pb::JobState::Succeeded)
    })
    .await;

    let t0 = Instant::now();
    let a = c
        .render_episode(request(&id, 3))
        .await
        .unwrap()
        .into_inner();
    eprintln!("200-step frames: {:?}", t0.elapsed());
    // Pendulum's 200-step limit: the reset frame, then one frame after each step.
    assert_eq!(a.steps, 200);
    assert_eq!(a.frames.len(), 201);
    assert_eq!(
        (a.rewards.len(), a.actions.len(), a.action_dim),
        (200, 200, 1)
    );
    assert!(a.truncated && !a.terminated && !a.random_policy);
    assert_eq!(a.policy_step, 1000);
    assert_eq!(a.env_id, "Pendulum-v1");
    assert!((a.dt - 0.05).abs() < 1e-6);
    let sum: f64 = a.rewards.iter().sum();
    assert!(
        (a.episode_return - sum).abs() < 1e-9,
        "{} vs {sum}",
        a.episode_return
    );
    assert!(a.actions.iter().all(|u| (-2.0..=2.0).contains(u)));
    assert_ne!(rod_end(&a.frames[0]), rod_end(&a.frames[200]));
    assert!(a.gif.is_empty());

    // The same seed is the same episode; another seed another one.
    let again = c
        .render_episode(request(&id, 3))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(again.rewards, a.rewards);
    assert_eq!(again.actions, a.actions);
    assert_eq!(again.frames, a.frames);
    let other = c
        .render_episode(request(&id, 4))
        .await
        .unwrap()
        .into_inner();
    assert_ne!(other.rewards, a.rewards);
    assert_ne!(rod_end(&other.frames[0]), rod_end(&a.frames[0]));

    // A shorter episode, a random policy asked for, and the best policy.
    let mut short = request(&id, 3);
    short.max_steps = 10;
    short.random_policy = true;
    let short = c.render_episode(short).await.unwrap().into_inner();
    assert_eq!((short.steps, short.frames.len()), (10, 11));
    assert!(short.random_policy && short.truncated && short.policy_step == 0);
    assert_ne!(short.actions[..], a.actions[..10]);
    let mut best = request(&id, 3);
    best.policy = pb::PolicyChoice::Best as i32;
    let best = c.render_episode(best).await.unwrap().into_inner();
    assert!(!best.random_policy && best.steps == 200);

    // A GIF of the same episode: one image per frame, drawn, moving.
    let mut as_gif = request(&id, 3);
    as_gif.format = pb::RenderFormat::Gif as i32;
    let t0 = Instant::now();
    let g = c.render_episode(as_gif).await.unwrap().into_inner();
    eprintln!(
        "200-step Pendulum GIF: {} bytes in {:?}",
        g.gif.len(),
        t0.elapsed()
    );
    assert!(g.frames.is_empty());
    assert_eq!(g.rewards, a.rewards);
    let (w, h, images) = decode_gif(&g.gif);
    assert_eq!((w, h), (400, 400));
    assert_eq!(images.len(), 201);
    assert!(variance(&images[0]) > 100.0 && variance(&images[200]) > 100.0);
    assert_ne!(images[0], images[200]);

    // A job with no policy yet (PENDING behind a running one) plays randomly.
    let running = start(&mut c, sac_pendulum(1_000_000)).await;
    let pending = start(&mut c, sac_pendulum(1000)).await;
    assert!(is(&state(&mut c, &pending).await, pb::JobState::Pending));
    let r = c
        .render_episode(request(&pending, 1))
        .await
        .unwrap()
        .into_inner();
    assert!(r.random_policy && r.policy_step == 0);
    assert_eq!((r.steps, r.frames.len()), (200, 201));
    let again = c
        .render_episode(request(&pending, 1))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(again.actions, r.actions, "random actions are seeded too");

    // Bad fields are refused by name.
    let refused = |mut f: Box<dyn FnMut(&mut pb::RenderEpisodeRequest)>| {
        let mut r = request(&id, 0);
        f(&mut r);
        r
    };
    let cases: Vec<(pb::RenderEpisodeRequest, Code, &str)> = vec![
        (
            refused(Box::new(|r| r.job_id = "job-x".into())),
            Code::InvalidArgument,
            "job_id",
        ),
        (
            refused(Box::new(|r| r.job_id = "job-99".into())),
            Code::NotFound,
            "job-99",
        ),
        (
            refused(Box::new(|r| r.policy = 7)),
            Code::InvalidArgument,
            "policy",
        ),
        (
            refused(Box::new(|r| r.format = 9)),
            Code::InvalidArgument,
            "format",
        ),
        (
            refused(Box::new(|r| r.max_steps = 10_001)),
            Code::InvalidArgument,
            "max_steps",
        ),
        (
            refused(Box::new(|r| r.width = 300)),
            Code::InvalidArgument,
            "width",
        ),
        (
            refused(Box::new(|r| {
                r.format = pb::RenderFormat::Gif as i32;
                r.width = 5000;
            })),
            Code::InvalidArgument,
            "width",
        ),
    ];
    for (req, code, field) in cases {
        let err = c.render_episode(req.clone()).await.unwrap_err();
        assert_eq!(err.code(), code, "{req:?}: {err:?}");
        assert!(err.message().contains(field), "{req:?}: {}", err.message());
    }
    c.stop_job(pb::StopJobRequest { job_id: running })
        .await
        .unwrap();
    server.terminate();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_lunar_lander_gif_of_a_thousand_steps_stays_small() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let spec = pb::JobSpec {
        env_id: "LunarLanderContinuous-v3".into(),
        ..sac_pendulum(1)
    };
    let id = start(&mut c, spec).await;
    wait_for(&mut c, &id, Duration::from_secs(60), |j| {
        is(j, pb::JobState::Succeeded)
    })
    .await;
    let mut req = request(&id, 2);
    req.random_policy = true;
    req.format = pb::RenderFormat::Gif as i32;
    let t0 = Instant::now();
    let g = c.render_episode(req).await.unwrap().into_inner();
    eprintln!(
        "LunarLander GIF of {} steps: {} bytes in {:?}",
        g.steps,
        g.gif.len(),
        t0.elapsed()
    );
    let (w, h, images) = decode_gif(&g.gif);
    assert_eq!((w, h), (400, 267));
    assert_eq!(images.len(), g.steps as usize + 1);
    assert!(variance(&images[0]) > 100.0);
    assert_ne!(images[0], images[images.len() - 1]);
    assert!(g.gif.len() < 4 << 20, "{} bytes", g.gif.len());
    server.terminate();
}
