//! Pictures of an environment's state: vector shapes in world coordinates.
//!
//! A [`Frame`] is data, not pixels: polygons, circles and line segments in the simulation's own
//! units with a view rectangle, read from the bodies' poses, so a frame can be drawn at any size
//! or checked against the state in a test. Frames are only built when asked for; stepping never
//! builds one.
//!
//! Pixels come from [`raster`], behind the cargo feature `raster` (tiny-skia): the server's GIFs
//! and the Python package's `rgb_array` images are drawn by it. Without the feature this crate
//! pulls in no graphics library.

#[cfg(feature = "raster")]
pub mod raster;

/// A colour, 8 bits per channel, straight (not premultiplied) alpha.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rgba(pub [u8; 4]);

impl Rgba {
    /// An opaque colour.
    pub const fn rgb(r: u8, g: u8, b: u8) -> Self {
        Self([r, g, b, 255])
    }
}

/// A point in world coordinates (x to the right, y up).
pub type Point = [f32; 2];

/// The geometry of one shape.
#[derive(Debug, Clone, PartialEq)]
pub enum Geometry {
    /// A filled polygon, its corners in order (either winding).
    Polygon(Vec<Point>),
    /// A filled circle.
    Circle {
        /// Centre.
        center: Point,
        /// Radius (world units).
        radius: f32,
    },
    /// A straight stroke with round ends.
    Line {
        /// One end.
        from: Point,
        /// The other end.
        to: Point,
        /// Stroke width (world units).
        width: f32,
    },
}

/// One named, coloured shape. The name says what it shows ("rod", "hull", "goal"), so clients and
/// tests can find a part without relying on the drawing order.
#[derive(Debug, Clone, PartialEq)]
pub struct Shape {
    /// What the shape shows.
    pub name: &'static str,
    /// Fill colour (stroke colour for lines).
    pub color: Rgba,
    /// Where it is.
    pub geometry: Geometry,
}

/// The world rectangle a frame shows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    /// Left edge.
    pub x_min: f32,
    /// Bottom edge.
    pub y_min: f32,
    /// Right edge.
    pub x_max: f32,
    /// Top edge.
    pub y_max: f32,
}

impl View {
    /// Width over height.
    pub fn aspect(&self) -> f32 {
        (self.x_max - self.x_min) / (self.y_max - self.y_min)
    }
}

/// One picture of an environment's state; shapes are drawn in order, later ones on top.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// The part of the world shown.
    pub view: View,
    /// Colour behind every shape.
    pub background: Rgba,
    /// Simulated time one step covers (s), so an animation of frames plays in real time.
    pub dt: f32,
    /// The shapes, back to front.
    pub shapes: Vec<Shape>,
}

impl Frame {
    /// An empty frame showing `view`.
    pub fn new(view: View, background: Rgba, dt: f32) -> Self {
        Self {
            view,
            background,
            dt,
            shapes: Vec::new(),
        }
    }

    /// Adds a filled polygon.
    pub fn polygon(&mut self, name: &'static str, color: Rgba, points: Vec<Point>) {
        self.push(name, color, Geometry::Polygon(points));
    }

    /// Adds a filled circle.
    pub fn circle(&mut self, name: &'static str, color: Rgba, center: Point, radius: f32) {
        self.push(name, color, Geometry::Circle { center, radius });
    }

    /// Adds a line segment.
    pub fn line(&mut self, name: &'static str, color: Rgba, from: Point, to: Point, width: f32) {
        self.push(name, color, Geometry::Line { from, to, width });
    }

    fn push(&mut self, name: &'static str, color: Rgba, geometry: Geometry) {
        self.shapes.push(Shape {
            name,
            color,
            geometry,
        });
    }

    /// The first shape called `name`.
    pub fn find(&self, name: &str) -> Option<&Shape> {
        self.shapes.iter().find(|s| s.name == name)
    }

    /// Every shape called `name`, in drawing order.
    pub fn find_all<'a>(&'a self, name: &'a str) -> impl Iterator<Item = &'a Shape> + 'a {
        self.shapes.iter().filter(move |s| s.name == name)
    }
}

/// The mean of a polygon's corners (its centroid for the regular shapes used here).
pub fn mean_point(points: &[Point]) -> Point {
    let n = points.len().max(1) as f32;
    let (x, y) = points
        .iter()
        .fold((0.0, 0.0), |(x, y), p| (x + p[0], y + p[1]));
    [x / n, y / n]
}
