//! Frames to a GIF: encodes [`dojo_envs::Frame`]s, drawn by `dojo_envs::render::raster` (the
//! one rasteriser, which the Python package's `rgb_array` images use too), as an animated GIF.
//!
//! The drawing lives in `dojo-envs` behind its `raster` feature, which this crate turns on:
//! learners and benchmarks build the environments without a graphics library, while the server
//! and the Python package share one rasteriser. What is here is the GIF's own business: its
//! size limit, palette and encoding.
//!
//! The GIF uses one fixed 256-colour palette (a 6x6x6 colour cube and 40 greys), so no frame is
//! quantised by search, and each image after the first holds only the rectangle that changed
//! since the one before (disposal "keep"): a pendulum's rod or a lander is a small part of its
//! picture, so most of every image is not sent again.

use std::borrow::Cow;

use dojo_envs::Frame;
use dojo_envs::render::raster::{Canvas, image_size};
use thiserror::Error;

pub use dojo_envs::render::raster::{DEFAULT_WIDTH, MAX_SIDE, MIN_SIDE, SizeError};

/// Most pixels (width x height x images) one GIF may take to draw, about 2.5 s of one core:
/// 1,000 steps of LunarLander at the default size take 107 million.
pub const MAX_GIF_PIXELS: u64 = 300_000_000;

/// Why a GIF could not be made.
#[derive(Debug, Error)]
pub enum RenderError {
    /// The requested size or the number of images is out of range.
    #[error(transparent)]
    Size(#[from] SizeError),
    /// There is nothing to draw.
    #[error("no frames to draw")]
    NoFrames,
    /// The encoder failed (it writes to memory, so this is a bug).
    #[error("encoding the GIF: {0}")]
    Encode(#[from] gif::EncodingError),
}

/// The fixed palette: 216 colours of a 6x6x6 cube, then 40 greys, as RGB triples.
fn palette() -> Vec<u8> {
    let mut p = Vec::with_capacity(256 * 3);
    for r in 0..6u32 {
        for g in 0..6u32 {
            for b in 0..6u32 {
                p.extend([r, g, b].map(|c| (c * 51) as u8));
            }
        }
    }
    for k in 0..40u32 {
        let v = (k * 255 / 39) as u8;
        p.extend([v, v, v]);
    }
    p
}

/// The palette index nearest to an opaque colour: a grey when the channels are nearly equal
/// (greys are common in these pictures and the cube has only 6), else the cube's nearest.
fn index(r: u8, g: u8, b: u8) -> u8 {
    let (lo, hi) = (r.min(g).min(b), r.max(g).max(b));
    if hi - lo < 12 {
        let v = (u32::from(r) + u32::from(g) + u32::from(b)) / 3;
        return 216 + ((v * 39 + 127) / 255) as u8;
    }
    let level = |c: u8| (u32::from(c) * 5 + 127) / 255;
    (36 * level(r) + 6 * level(g) + level(b)) as u8
}

/// An animated GIF of `frames` at `width` pixels wide (0: [`DEFAULT_WIDTH`]), each shown for its
/// frame's `dt`, looping.
pub fn gif(frames: &[Frame], width: u32) -> Result<Vec<u8>, RenderError> {
    let first = frames.first().ok_or(RenderError::NoFrames)?;
    let (w, h) = image_size(first, width)?;
    let pixels = u64::from(w) * u64::from(h) * frames.len() as u64;
    if pixels > MAX_GIF_PIXELS {
        return Err(SizeError::width(format!(
            "{} images of {w}x{h} pixels are {pixels} pixels to draw, more than \
             {MAX_GIF_PIXELS}: ask for a smaller width or fewer max_steps",
            frames.len()
        ))
        .into());
    }
    let mut canvas = Canvas::new(w, h)?;
    // GIF delays are in hundredths of a second; at least 2, below which viewers slow down.
    let delay = ((first.dt * 100.0).round() as u16).max(2);
    let mut out = Vec::new();
    {
        let (w16, h16) = (w as u16, h as u16);
        let mut encoder = gif::Encoder::new(&mut out, w16, h16, &palette())?;
        encoder.set_repeat(gif::Repeat::Infinite)?;
        let n = (w * h) as usize;
        let mut previous: Vec<u8> = Vec::new();
        let mut current = vec![0u8; n];
        let mut patch = Vec::with_capacity(n);
        for frame in frames {
            canvas.draw(frame);
            // Every pixel is opaque (the background is), so premultiplied equals straight.
            for (i, px) in canvas.rgba().chunks_exact(4).enumerate() {
                current[i] = index(px[0], px[1], px[2]);
            }
            let (left, top, pw, ph) = if previous.is_empty() {
                (0, 0, w as usize, h as usize)
            } else {
                changed_rect(&previous, &current, w as usize, h as usize)
            };
            patch.clear();
            for y in top..top + ph {
                patch.extend_from_slice(&current[y * w as usize + left..][..pw]);
            }
            encoder.write_frame(&gif::Frame {
                left: left as u16,
                top: top as u16,
                width: pw as u16,
                height: ph as u16,
                delay,
                dispose: gif::DisposalMethod::Keep,
                buffer: Cow::Borrowed(&patch),
                ..gif::Frame::default()
            })?;
            std::mem::swap(&mut previous, &mut current);
            if current.is_empty() {
                current = vec![0u8; n];
            }
        }
    }
    Ok(out)
}

/// The smallest rectangle `(left, top, width, height)` holding every pixel that differs; one
/// pixel in the corner when none does (a GIF image cannot be empty).
fn changed_rect(a: &[u8], b: &[u8], w: usize, h: usize) -> (usize, usize, usize, usize) {
    let (mut x0, mut y0, mut x1, mut y1) = (w, h, 0, 0);
    for y in 0..h {
        let (ra, rb) = (&a[y * w..][..w], &b[y * w..][..w]);
        if ra == rb {
            continue;
        }
        let first = ra.iter().zip(rb).position(|(p, q)| p != q).unwrap_or(0);
        let last = w
            - 1
            - ra.iter()
                .rev()
                .zip(rb.iter().rev())
                .position(|(p, q)| p != q)
                .unwrap_or(0);
        x0 = x0.min(first);
        x1 = x1.max(last);
        y0 = y0.min(y);
        y1 = y;
    }
    if x0 > x1 {
        return (0, 0, 1, 1);
    }
    (x0, y0, x1 - x0 + 1, y1 - y0 + 1)
}
