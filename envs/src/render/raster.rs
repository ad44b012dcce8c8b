//! Frames to pixels (cargo feature `raster`): draws a [`Frame`] into an RGBA image with
//! tiny-skia.
//!
//! This is the one rasteriser of dojo: the server's RenderEpisode GIFs and the Python package's
//! `render_mode="rgb_array"` both draw through [`Canvas::draw`], so a picture is the same pixels
//! wherever it is made. It is a feature, off by default, because learners and benchmarks build
//! this crate too and need no graphics library; the server and the Python package turn it on.
//!
//! The frame's view rectangle fills the image, y up; fills and round-capped strokes are
//! anti-aliased. tiny-skia stays private: a [`Canvas`] hands out bytes, not tiny-skia types.

use thiserror::Error;
use tiny_skia::{Color, FillRule, LineCap, Paint, PathBuilder, Pixmap, Stroke, Transform};

use super::{Frame, Geometry, Rgba};

/// Width of an image when none is asked for (`width` 0; pixels).
pub const DEFAULT_WIDTH: u32 = 400;
/// Smallest image side (pixels).
pub const MIN_SIDE: u32 = 16;
/// Largest image side (pixels).
pub const MAX_SIDE: u32 = 800;

/// An image size out of range, naming the field that sets it.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("{field}: {message}")]
pub struct SizeError {
    /// The request field (or argument) to change.
    pub field: &'static str,
    /// What is wrong and what is allowed.
    pub message: String,
}

impl SizeError {
    /// A size error about the `width` field.
    pub fn width(message: impl Into<String>) -> Self {
        Self {
            field: "width",
            message: message.into(),
        }
    }
}

/// The image size `(width, height)` for frames of `frame`'s view at `width` pixels (0: the
/// default), the height following the view's aspect; both sides within [`MIN_SIDE`] to
/// [`MAX_SIDE`].
pub fn image_size(frame: &Frame, width: u32) -> Result<(u32, u32), SizeError> {
    let width = if width == 0 { DEFAULT_WIDTH } else { width };
    if !(MIN_SIDE..=MAX_SIDE).contains(&width) {
        return Err(SizeError::width(format!(
            "{width} is outside {MIN_SIDE} to {MAX_SIDE} pixels"
        )));
    }
    let aspect = frame.view.aspect();
    let height = (width as f32 / aspect).round();
    if !(height.is_finite() && (MIN_SIDE as f32..=MAX_SIDE as f32).contains(&height)) {
        return Err(SizeError::width(format!(
            "at {width} pixels wide the view ({aspect:.3} wide per unit high) would be \
             {height} pixels high, outside {MIN_SIDE} to {MAX_SIDE}"
        )));
    }
    Ok((width, height as u32))
}

/// An RGB image: `height` rows of `width` pixels from the top, 3 bytes each.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbImage {
    /// Pixels per row.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// `width * height * 3` bytes, row-major from the top-left pixel.
    pub data: Vec<u8>,
}

/// `frame` drawn at `width` pixels wide (0: [`DEFAULT_WIDTH`]) as an RGB image; see
/// [`Canvas::write_rgb`] for what becomes of transparency.
pub fn rgb_image(frame: &Frame, width: u32) -> Result<RgbImage, SizeError> {
    let mut canvas = Canvas::for_frame(frame, width)?;
    canvas.draw(frame);
    let mut data = vec![0; canvas.rgb_len()];
    canvas.write_rgb(&mut data);
    Ok(RgbImage {
        width: canvas.width(),
        height: canvas.height(),
        data,
    })
}

/// An RGBA image frames are drawn into, kept to draw the next frame without allocating.
#[derive(Debug, Clone)]
pub struct Canvas {
    pixmap: Pixmap,
}

impl Canvas {
    /// A `width` x `height` canvas; both sides within [`MIN_SIDE`] to [`MAX_SIDE`].
    pub fn new(width: u32, height: u32) -> Result<Self, SizeError> {
        let sides = MIN_SIDE..=MAX_SIDE;
        if !(sides.contains(&width) && sides.contains(&height)) {
            return Err(SizeError::width(format!(
                "a {width}x{height} image has a side outside {MIN_SIDE} to {MAX_SIDE} pixels"
            )));
        }
        let pixmap = Pixmap::new(width, height)
            .ok_or_else(|| SizeError::width(format!("cannot make a {width}x{height} image")))?;
        Ok(Self { pixmap })
    }

    /// A canvas of [`image_size`]`(frame, width)`, for frames with `frame`'s view.
    pub fn for_frame(frame: &Frame, width: u32) -> Result<Self, SizeError> {
        let (w, h) = image_size(frame, width)?;
        Self::new(w, h)
    }

    /// Pixels per row.
    pub fn width(&self) -> u32 {
        self.pixmap.width()
    }

    /// Rows.
    pub fn height(&self) -> u32 {
        self.pixmap.height()
    }

    /// Draws `frame` over the whole canvas: its background, then its shapes back to front,
    /// the view rectangle filling the image with y up.
    pub fn draw(&mut self, frame: &Frame) {
        let pixmap = &mut self.pixmap;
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

    /// The pixels as premultiplied RGBA, row-major from the top-left, 4 bytes each. Where the
    /// frame's background is opaque (every dojo environment's is) so is every pixel, and
    /// premultiplied equals straight alpha.
    pub fn rgba(&self) -> &[u8] {
        self.pixmap.data()
    }

    /// The pixel in column `x` of row `y` (from the top) as premultiplied RGBA; `None` outside.
    pub fn pixel(&self, x: u32, y: u32) -> Option<[u8; 4]> {
        if x >= self.width() || y >= self.height() {
            // tiny-skia's own `pixel` only checks the index, so (width, 0) would be (0, 1).
            return None;
        }
        let p = self.pixmap.pixel(x, y)?;
        Some([p.red(), p.green(), p.blue(), p.alpha()])
    }

    /// Bytes of the RGB image [`Canvas::write_rgb`] writes: `width * height * 3`.
    pub fn rgb_len(&self) -> usize {
        self.width() as usize * self.height() as usize * 3
    }

    /// Writes the pixels into `out` as RGB, row-major from the top-left, 3 bytes each. A pixel
    /// that is not opaque comes out as if drawn over black (its premultiplied colour).
    ///
    /// # Panics
    ///
    /// When `out` is not [`Canvas::rgb_len`] bytes long.
    pub fn write_rgb(&self, out: &mut [u8]) {
        let (w, h) = (self.width(), self.height());
        assert_eq!(out.len(), self.rgb_len(), "RGB buffer for a {w}x{h} canvas");
        for (o, p) in out.chunks_exact_mut(3).zip(self.rgba().chunks_exact(4)) {
            o.copy_from_slice(&p[..3]);
        }
    }
}

fn color(c: Rgba) -> Color {
    let [r, g, b, a] = c.0;
    Color::from_rgba8(r, g, b, a)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::View;

    /// A red square in the lower left of a white 2 x 1 view.
    fn square(at: f32) -> Frame {
        let view = View {
            x_min: 0.0,
            y_min: 0.0,
            x_max: 2.0,
            y_max: 1.0,
        };
        let mut f = Frame::new(view, Rgba::rgb(255, 255, 255), 0.05);
        f.polygon(
            "box",
            Rgba::rgb(255, 0, 0),
            vec![[at, 0.0], [at + 0.5, 0.0], [at + 0.5, 0.5], [at, 0.5]],
        );
        f
    }

    #[test]
    fn y_is_up_and_the_view_fills_the_image() {
        let mut canvas = Canvas::new(40, 20).unwrap();
        canvas.draw(&square(0.0));
        let at = |x, y| canvas.pixel(x, y).unwrap();
        // The box is in the lower left quarter: bottom rows of the image, left columns.
        assert_eq!(at(2, 17), [255, 0, 0, 255]);
        assert_eq!(at(2, 2), [255; 4], "above the box is white");
        assert_eq!(at(30, 17), [255; 4], "right of it too");
        assert_eq!(canvas.pixel(40, 0), None, "not the next row's first pixel");
        assert_eq!(canvas.pixel(0, 20), None);
    }

    #[test]
    fn rgb_is_rgba_without_alpha_row_major_from_the_top() {
        let image = rgb_image(&square(0.0), 40).unwrap();
        assert_eq!((image.width, image.height), (40, 20));
        assert_eq!(image.data.len(), 40 * 20 * 3);
        let at = |x: usize, y: usize| &image.data[(y * 40 + x) * 3..][..3];
        assert_eq!(at(2, 17), [255, 0, 0]);
        assert_eq!(at(2, 2), [255, 255, 255]);
        let mut canvas = Canvas::for_frame(&square(0.0), 40).unwrap();
        canvas.draw(&square(0.0));
        let rgb: Vec<u8> = canvas
            .rgba()
            .chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect();
        assert_eq!(rgb, image.data);
    }

    #[test]
    fn a_translucent_background_comes_out_over_black() {
        let mut f = square(0.0);
        f.background = Rgba([255, 255, 255, 0]);
        let image = rgb_image(&f, 40).unwrap();
        assert_eq!(&image.data[..3], [0, 0, 0]);
    }

    #[test]
    fn sizes_follow_the_view_and_out_of_range_ones_name_the_width() {
        assert_eq!(
            image_size(&square(0.0), 0),
            Ok((DEFAULT_WIDTH, DEFAULT_WIDTH / 2))
        );
        assert_eq!(image_size(&square(0.0), 601), Ok((601, 301)));
        for width in [8, 801, 5000] {
            let err = image_size(&square(0.0), width).unwrap_err();
            assert_eq!(err.field, "width");
            assert!(err.to_string().starts_with("width: "), "{err}");
        }
        // 20 wide makes the 2 x 1 view 10 high: too small.
        let err = image_size(&square(0.0), 20).unwrap_err().to_string();
        assert!(err.contains("10 pixels high"), "{err}");
        assert!(Canvas::new(16, 801).is_err() && Canvas::new(15, 16).is_err());
    }
}
