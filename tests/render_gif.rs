//! The GIF encoder on its own: images after the first carry only what changed, and sizes out of
//! range are refused naming the field. (The drawing itself, y up and the view filling the
//! image, is tested with the rasteriser in `dojo_envs::render::raster`.)

use dojo::render::{RenderError, gif};
use dojo_envs::{Frame, Rgba, View};

fn square(at: f32) -> Frame {
    let view = View {
        x_min: 0.0,
        y_min: 0.0,
        x_max: 2.0,
        y_max: 1.0,
    };
    let mut f = Frame::new(view, Rgba::rgb(255, 255, 255), 0.05);
    let red = Rgba::rgb(255, 0, 0);
    f.polygon(
        "box",
        red,
        vec![[at, 0.0], [at + 0.5, 0.0], [at + 0.5, 0.5], [at, 0.5]],
    );
    f
}

#[test]
fn only_changed_rectangles_follow_the_first_image() {
    let frames: Vec<Frame> = (0..5).map(|k| square(0.2 * k as f32)).collect();
    let bytes = gif(&frames, 64).unwrap();
    let mut options = gif::DecodeOptions::new();
    options.set_color_output(gif::ColorOutput::Indexed);
    let mut decoder = options.read_info(&bytes[..]).unwrap();
    let mut sizes = Vec::new();
    while let Some(f) = decoder.read_next_frame().unwrap() {
        sizes.push((f.width, f.height, f.delay));
    }
    assert_eq!(sizes.len(), 5);
    assert_eq!(sizes[0], (64, 32, 5));
    assert!(
        sizes[1..].iter().all(|&(w, h, _)| w < 64 && h <= 16),
        "{sizes:?}"
    );
}

#[test]
fn sizes_out_of_range_name_the_width() {
    for width in [8, 801, 5000] {
        let err = gif(&[square(0.0)], width).unwrap_err().to_string();
        assert!(err.starts_with("width:"), "{err}");
    }
    assert!(matches!(gif(&[], 0), Err(RenderError::NoFrames)));
}

/// A thousand LunarLander frames (seeded random episodes back to back, since a random lander
/// crashes within a few hundred steps) make a GIF that decodes to a thousand images and stays
/// far below a client's 4 MiB message limit.
#[test]
fn a_thousand_lunar_lander_frames_make_a_small_gif() {
    use dojo_envs::{Params, ResetOptions, make};
    use rand::{RngExt, SeedableRng};
    let mut env = make("LunarLanderContinuous-v3", &Params::new()).unwrap();
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(1);
    env.reset(Some(1), &ResetOptions::default()).unwrap();
    let mut frames = vec![env.frame()];
    while frames.len() < 1001 {
        let action = [
            rng.random_range(-1.0f32..1.0),
            rng.random_range(-1.0f32..1.0),
        ];
        if env.step(&action).unwrap().done() {
            env.reset(None, &ResetOptions::default()).unwrap();
        }
        frames.push(env.frame());
    }
    let t0 = std::time::Instant::now();
    let bytes = gif(&frames, 0).unwrap();
    eprintln!(
        "1001 LunarLander frames: {} bytes in {:?}",
        bytes.len(),
        t0.elapsed()
    );
    let mut options = gif::DecodeOptions::new();
    options.set_color_output(gif::ColorOutput::Indexed);
    let mut decoder = options.read_info(&bytes[..]).unwrap();
    assert_eq!((decoder.width(), decoder.height()), (400, 267));
    let mut images = 0;
    while let Some(f) = decoder.read_next_frame().unwrap() {
        assert_eq!(f.delay, 2, "1/50 s per step");
        images += 1;
    }
    assert_eq!(images, 1001);
    assert!(bytes.len() < 4 << 20, "{} bytes", bytes.len());
}
