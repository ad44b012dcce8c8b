//! Frames to pixels: rasterises [`dojo_envs::Frame`]s with tiny-skia and encodes them as an
//! animated GIF.
//!
//! This lives in the server's crate, not in `dojo-envs`: the environments describe what to draw
//! as data and stay free of graphics libraries (learners and the Python package build them
//! too), while drawing is only needed where a person looks at an episode.
//!
//! The GIF uses one fixed 256-colour palette (a 6x6x6 colour cube and 40 greys), so no frame is
//! quantised by search, and each image after the first holds only the rectangle that changed
//! since the one before (disposal "keep"): a pendulum's rod or a lander is a small part of its
//! picture, so most of every image is not sent again.

use std::borrow::Cow;

use dojo_envs::{Frame, Geometry, Rgba};
use thiserror::Error;
use tiny_skia::{Color, FillRule, LineCap, Paint, PathBuilder, Pixmap, Stroke, Transform};

/// Default GIF width (pixels).
pub const DEFAULT_WIDTH: u32 = 400;
/// Smallest and largest GIF side (pixels).
pub const MIN_SIDE: u32 = 16;
/// Largest GIF side (pixels).
pub const MAX_SIDE: u32 = 800;
/// Most pixels (width x height x images) one GIF may take to draw, about 2.5 s of one core:
/// 1,000 steps of LunarLander at the default size take 107 million.
pub const MAX_GIF_PIXELS: u64 = 300_000_000;

/// Why a GIF could not be made.
#[derive(Debug, Error)]
pub enum RenderError {
    /// The requested size or the number of images is out of range.
    #[error("{field}: {message}")]
    Size {
        /// The request field to change.
        field: &'static str,
        /// What is wrong and what is allowed.
        message: String,
    },
    /// There is nothing to draw.
    #[error("no frames to draw")]
    NoFrames,
    /// The encoder failed (it writes to memory, so this is a bug).
    #[error("encoding the GIF: {0}")]
    Encode(#[from] gif::EncodingError),
}

/// The image size for frames of `view`'s aspect at `width` pixels (0: the default).
pub fn image_size(frame: &Frame, width: u32) -> Result<(u32, u32), RenderError> {
    let width = if width == 0 { DEFAULT_WIDTH } else { width };
    if !(MIN_SIDE..=MAX_SIDE).contains(&width) {
        return Err(RenderError::Size {
            field: "width",
            message: format!("{width} is outside {MIN_SIDE} to {MAX_SIDE} pixels"),
        });
    }
    let aspect = frame.view.aspect();
    let height = (width as f32 / aspect).round();
    if !(height.is_finite() && (MIN_SIDE as f32..=MAX_SIDE as f32).contains(&height)) {
        return Err(RenderError::Size {
            field: "width",
            message: format!(
                "at {width} pixels wide the view ({aspect:.3} wide per unit high) would be \
                 {height} pixels high, outside {MIN_SIDE} to {MAX_SIDE}"
            ),
        });
    }
    Ok((width, height as u32))
}

/// Draws `frame` into `pixmap`, the frame's view filling the image with y up.
pub fn draw(frame: &Frame, pixmap: &mut Pixmap) {
    let v = frame.view;
    let sx = pixmap.width() as f32 / (v.x_max - v.x_min);
    let sy = pixmap.height() as f32 / (v.y_max - v.y_min);
    let to_pixels = Transform::from_row(sx, 0.0, 0.0, -sy, -v.x_min * sx, v.y_max * sy);
    pixmap.fill(color(frame.background));
    let mut paint = Paint {
        anti_alias: true,
        ..Paint::default()
    };
    for shape in &frame.shapes {
        paint.set_color(color(shape.color));
        match &shape.geometry {
            Geometry::Polygon(points) => {
                let mut path = PathBuilder::new();
                let mut corners = points.iter();
                if let Some(p) = corners.next() {
                    path.move_to(p[0], p[1]);
                }
                for p in corners {
                    path.line_to(p[0], p[1]);
                }
                path.close();
                // A degenerate polygon (fewer than 3 corners) has no path; nothing to fill.
                if let Some(path) = path.finish() {
                    pixmap.fill_path(&path, &paint, FillRule::Winding, to_pixels, None);
                }
            }
            Geometry::Circle { center, radius } => {
                if let Some(path) = PathBuilder::from_circle(center[0], center[1], *radius) {
                    pixmap.fill_path(&path, &paint, FillRule::Winding, to_pixels, None);
                }
            }
            Geometry::Line { from, to, width } => {
                let mut path = PathBuilder::new();
                path.move_to(from[0], from[1]);
                path.line_to(to[0], to[1]);
                let stroke = Stroke {
                    width: *width,
                    line_cap: LineCap::Round,
                    ..Stroke::default()
                };
                if let Some(path) = path.finish() {
                    pixmap.stroke_path(&path, &paint, &stroke, to_pixels, None);
                }
            }
        }
    }
}

fn color(c: Rgba) -> Color {
    let [r, g, b, a] = c.0;
    Color::from_rgba8(r, g, b, a)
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
        return Err(RenderError::Size {
            field: "width",
            message: format!(
                "{} images of {w}x{h} pixels are {pixels} pixels to draw, more than \
                 {MAX_GIF_PIXELS}: ask for a smaller width or fewer max_steps",
                frames.len()
            ),
        });
    }
    let mut pixmap = Pixmap::new(w, h).ok_or_else(|| RenderError::Size {
        field: "width",
        message: format!("cannot make a {w}x{h} image"),
    })?;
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
            draw(frame, &mut pixmap);
            // Every pixel is opaque (the background is), so premultiplied equals straight.
            for (i, px) in pixmap.data().chunks_exact(4).enumerate() {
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
