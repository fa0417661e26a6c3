//! Allocentric RGB rendering with tiny-skia, in X-MAGICAL's look.
//!
//! The camera shows `[-VIEW_HALF, VIEW_HALF]^2` (the arena zoomed out by 1.02), y up. Draw order:
//! background, floor, goal, debris, fingers, robot body, eyes. No anti-aliasing, as in the
//! original; every outlined shape is drawn as its outline colour and then its fill colour inset by
//! the outline width (`max(1, round(size / 192))` px, 2 px at 384). Floor and goal are drawn once
//! per goal colour; each frame restores and converts only the rectangles the moving objects cover. Circles are regular polygons
//! with one vertex per 4 px of frame size (16 to 100; X-MAGICAL always uses 100). Eyes look along the heading;
//! X-MAGICAL's pupils also lag the body's rotation, which is not reproduced.

use crate::colour::{self, Rgb};
use crate::config::{Colour, DebrisShape};
use crate::embodiment::{self, EmbodimentSpec};
use crate::error::{EnvError, Result};
use crate::layout::EpisodeInit;
use crate::shape;
use crate::world::{Pose2, World, ARENA_HALF, GOAL_XYXY};
use tiny_skia::{FillRule, Paint, Path, PathBuilder, Pixmap, Transform};

/// Half-width of the camera's view in world units.
pub const VIEW_HALF: f32 = ARENA_HALF * 1.02;
/// Smallest and largest supported frame size.
pub const FRAME_SIZE_RANGE: std::ops::RangeInclusive<u32> = 16..=2048;
const EYE_SEGMENTS: usize = 24;
// The per-shape caches below are arrays of this length.
const _: () = assert!(DebrisShape::ALL.len() == 6);

/// World `(x, y)` to pixel `(px, py)` in a `size x size` frame (x right, y down).
pub fn world_to_px(x: f32, y: f32, size: u32) -> (f32, f32) {
    let s = size as f32 / (2.0 * VIEW_HALF);
    ((x + VIEW_HALF) * s, (VIEW_HALF - y) * s)
}

/// Inradius of a debris outline: how far the outline can be inset before it vanishes.
fn inradius(shape: DebrisShape) -> f32 {
    let o = shape::outline(shape);
    let r = (o[0][0] * o[0][0] + o[0][1] * o[0][1]).sqrt();
    match shape {
        DebrisShape::Circle => shape::DEBRIS_SIZE,
        DebrisShape::Star => shape::STAR_INNER_RADIUS * 0.9,
        _ => r * (std::f32::consts::PI / o.len() as f32).cos(),
    }
}

/// A reusable renderer for one frame size. Holds its pixmap and path storage, so rendering a frame
/// allocates nothing of its own after the first.
pub struct Renderer {
    size: u32,
    pixmap: Pixmap,
    builder: Option<PathBuilder>,
    outlines: [Vec<[f32; 2]>; 6],
    inradii: [f32; 6],
    /// Unit circle for the robot disc and circle debris, and a coarser one for eyes.
    unit_circle: Vec<[f32; 2]>,
    unit_eye: Vec<[f32; 2]>,
    /// The static layer (background, floor, goal) for one goal colour, as RGBA and as RGB.
    background: Option<StaticLayer>,
    /// Pixel rectangles `[x0, y0, x1, y1)` drawn over the static layer in the current frame.
    dirty: Vec<[usize; 4]>,
    /// Whether fills are recorded in `dirty` (off while drawing the static layer).
    track_dirty: bool,
}

/// Floor and goal for one goal colour.
struct StaticLayer {
    goal_colour: Colour,
    rgba: Vec<u8>,
    rgb: Vec<u8>,
}

fn unit_polygon(segments: usize) -> Vec<[f32; 2]> {
    (0..segments)
        .map(|i| {
            let a = std::f32::consts::TAU * i as f32 / segments as f32;
            [a.cos(), a.sin()]
        })
        .collect()
}

impl std::fmt::Debug for Renderer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Renderer").field("size", &self.size).finish()
    }
}

fn shape_index(s: DebrisShape) -> usize {
    DebrisShape::ALL.iter().position(|&x| x == s).unwrap_or(0)
}

impl Renderer {
    /// A renderer for `size x size` frames.
    pub fn new(size: u32) -> Result<Self> {
        if !FRAME_SIZE_RANGE.contains(&size) {
            return Err(EnvError::FrameSize(size));
        }
        let pixmap = Pixmap::new(size, size).ok_or(EnvError::FrameSize(size))?;
        // X-MAGICAL draws 100-gons; below 400 px fewer segments look the same (one per 4 px).
        let segments = ((size as usize) / 4).clamp(16, shape::CIRCLE_SEGMENTS);
        let unit_circle = unit_polygon(segments);
        let outlines: [Vec<[f32; 2]>; 6] = std::array::from_fn(|i| match DebrisShape::ALL[i] {
            DebrisShape::Circle => {
                unit_circle.iter().map(|p| [p[0] * shape::DEBRIS_SIZE, p[1] * shape::DEBRIS_SIZE]).collect()
            }
            s => shape::outline(s),
        });
        let inradii: [f32; 6] = std::array::from_fn(|i| inradius(DebrisShape::ALL[i]));
        let unit_eye = unit_polygon(((size as usize) / 16).clamp(8, EYE_SEGMENTS));
        Ok(Self {
            size,
            pixmap,
            builder: Some(PathBuilder::new()),
            outlines,
            inradii,
            unit_circle,
            unit_eye,
            background: None,
            dirty: Vec::new(),
            track_dirty: false,
        })
    }

    /// The frame size in pixels.
    pub fn size(&self) -> u32 {
        self.size
    }

    /// Adds a closed polygon (world coordinates) to `pb`, recording its pixel box as drawn over.
    fn add_poly(&mut self, pb: &mut PathBuilder, pts: &mut dyn Iterator<Item = [f32; 2]>) {
        let mut first = true;
        let mut bb = [f32::INFINITY, f32::INFINITY, f32::NEG_INFINITY, f32::NEG_INFINITY];
        for [x, y] in pts {
            let (px, py) = world_to_px(x, y, self.size);
            bb = [bb[0].min(px), bb[1].min(py), bb[2].max(px), bb[3].max(py)];
            if first {
                pb.move_to(px, py);
                first = false;
            } else {
                pb.line_to(px, py);
            }
        }
        pb.close();
        if self.track_dirty && bb[0] <= bb[2] {
            self.mark_dirty(bb);
        }
    }

    /// Fills every polygon in `pb` with one colour (one tiny-skia call: its fixed cost per fill is
    /// most of a small frame's rendering time), and keeps the builder's storage.
    fn paint(&mut self, colour: Rgb, pb: PathBuilder) {
        let mut paint = Paint { anti_alias: false, ..Paint::default() };
        paint.set_color_rgba8(colour[0], colour[1], colour[2], 255);
        match pb.finish() {
            Some(path) => {
                self.pixmap.fill_path(&path, &paint, FillRule::Winding, Transform::identity(), None);
                self.builder = Some(Path::clear(path));
            }
            None => self.builder = Some(PathBuilder::new()),
        }
    }

    fn fill(&mut self, colour: Rgb, pts: &mut dyn Iterator<Item = [f32; 2]>) {
        let mut pb = self.builder.take().unwrap_or_default();
        self.add_poly(&mut pb, pts);
        self.paint(colour, pb);
    }

    /// Records a pixel box `[x0, y0, x1, y1]` (with one pixel of slack) as drawn over.
    fn mark_dirty(&mut self, bb: [f32; 4]) {
        let s = self.size as f32;
        let clamp = |v: f32| v.clamp(0.0, s) as usize;
        self.dirty.push([clamp(bb[0] - 1.0), clamp(bb[1] - 1.0), clamp(bb[2] + 2.0), clamp(bb[3] + 2.0)]);
    }

    /// A rectangle with half extents `half` at `pose`, outlined.
    fn rect(&mut self, pose: Pose2, half: [f32; 2], fill: Rgb, outline: Rgb, w: f32) {
        // A long, thin, rotated rectangle (the sticks) has a bounding box far larger than itself:
        // record it as the boxes of a few pieces along its length instead.
        let (long, short) = (half[0].max(half[1]), half[0].min(half[1]).max(1e-6));
        let pieces = ((long / short) / 2.0).floor() as usize;
        let tracked = self.track_dirty;
        if tracked && pieces >= 2 {
            let at = Placer::new(pose);
            let along_x = half[0] >= half[1];
            for k in 0..pieces {
                let (t0, t1) = (
                    -long + 2.0 * long * k as f32 / pieces as f32,
                    -long + 2.0 * long * (k + 1) as f32 / pieces as f32,
                );
                let mut bb = [f32::INFINITY, f32::INFINITY, f32::NEG_INFINITY, f32::NEG_INFINITY];
                for (t, u) in [(t0, -short), (t1, -short), (t1, short), (t0, short)] {
                    let p = if along_x { [t, u] } else { [u, t] };
                    let [x, y] = at.place(p, 1.0);
                    let (px, py) = world_to_px(x, y, self.size);
                    bb = [bb[0].min(px), bb[1].min(py), bb[2].max(px), bb[3].max(py)];
                }
                self.mark_dirty(bb);
            }
            self.track_dirty = false;
        }
        for (c, inset) in [(outline, 0.0), (fill, w)] {
            let (hx, hy) = ((half[0] - inset).max(0.0), (half[1] - inset).max(0.0));
            let corners = [[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]];
            let at = Placer::new(pose);
            self.fill(c, &mut corners.iter().map(|&p| at.place(p, 1.0)));
        }
        self.track_dirty = tracked;
    }

    /// Background, floor and goal zone.
    fn draw_static(&mut self, goal_colour: Colour, w: f32) {
        // The floor is drawn over the whole frame and the margin outside it repainted as four
        // strips, so each pixel is written about once.
        let fl = colour::FLOOR;
        self.pixmap.fill(tiny_skia::Color::from_rgba8(fl[0], fl[1], fl[2], 255));
        let (a, m) = (ARENA_HALF, VIEW_HALF);
        self.frame_strips(colour::BACKGROUND, a, m);
        self.frame_strips(colour::FLOOR_OUTLINE, a - 0.5 * w, a);
        let (gf, go) = colour::goal(goal_colour);
        let gy = (GOAL_XYXY[1] + ARENA_HALF) / 2.0;
        let goal_pose = Pose2 { xy: [0.0, gy], angle_rad: 0.0 };
        self.rect(goal_pose, [ARENA_HALF, (ARENA_HALF - GOAL_XYXY[1]) / 2.0], gf, go, w);
    }

    /// Paints the band between the squares of half-width `inner` and `outer` around the origin.
    fn frame_strips(&mut self, colour: Rgb, inner: f32, outer: f32) {
        let (mid, half) = ((outer + inner) / 2.0, (outer - inner) / 2.0);
        let strips = [
            ([0.0, mid], [outer, half]),
            ([0.0, -mid], [outer, half]),
            ([mid, 0.0], [half, inner]),
            ([-mid, 0.0], [half, inner]),
        ];
        for (xy, [hx, hy]) in strips {
            let corners = [[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]];
            self.fill(colour, &mut corners.iter().map(|p| [xy[0] + p[0], xy[1] + p[1]]));
        }
    }

    /// The robot's disc.
    fn disc(&mut self, centre: [f32; 2], r: f32, colour: Rgb) {
        let unit = std::mem::take(&mut self.unit_circle);
        self.fill(colour, &mut unit.iter().map(|p| [centre[0] + r * p[0], centre[1] + r * p[1]]));
        self.unit_circle = unit;
    }

    /// Renders the world into `out_rgb` (`size * size * 3` bytes, row-major, RGB).
    pub fn render_into(
        &mut self,
        world: &World,
        init: &EpisodeInit,
        emb: &EmbodimentSpec,
        out_rgb: &mut [u8],
    ) -> Result<()> {
        let n = (self.size * self.size * 3) as usize;
        if out_rgb.len() != n {
            return Err(EnvError::BufferSize { what: "frame", expected: n, got: out_rgb.len() });
        }
        let w_px = ((self.size as f32 / 192.0).round()).max(1.0);
        let w = w_px * 2.0 * VIEW_HALF / self.size as f32;
        // Floor and goal do not move within an episode: they are drawn once per goal colour, and
        // each frame only the rectangles the last frame drew over are restored (and converted).
        let size = self.size as usize;
        match &self.background {
            Some(bg) if bg.goal_colour == init.goal_colour => {
                let data = self.pixmap.data_mut();
                for r in &self.dirty {
                    for y in r[1]..r[3] {
                        let row = (y * size + r[0]) * 4..(y * size + r[2]) * 4;
                        data[row.clone()].copy_from_slice(&bg.rgba[row]);
                    }
                }
            }
            _ => {
                self.track_dirty = false;
                self.draw_static(init.goal_colour, w);
                let rgba = self.pixmap.data().to_vec();
                let mut rgb = vec![0u8; n];
                rgba_to_rgb(&rgba, &mut rgb);
                self.background = Some(StaticLayer { goal_colour: init.goal_colour, rgba, rgb });
            }
        }
        self.dirty.clear();
        self.track_dirty = true;

        // Debris of one colour go in one fill for their outlines and one for their insides (they
        // never overlap, so the order between them does not matter).
        for c in Colour::ALL.iter().copied().filter(|&c| init.debris.iter().any(|d| d.colour == c)) {
            let (fill, line) = colour::debris(c);
            for (paint, outer) in [(line, true), (fill, false)] {
                let mut pb = self.builder.take().unwrap_or_default();
                for (i, d) in init.debris.iter().enumerate().filter(|(_, d)| d.colour == c) {
                    let k = shape_index(d.shape);
                    let s = if outer { 1.0 } else { ((self.inradii[k] - w) / self.inradii[k]).max(0.0) };
                    let at = Placer::new(world.debris_pose(i));
                    let outline = std::mem::take(&mut self.outlines[k]);
                    self.add_poly(&mut pb, &mut outline.iter().map(|&p| at.place(p, s)));
                    self.outlines[k] = outline;
                }
                self.paint(paint, pb);
            }
        }

        let robot = world.robot_pose();
        let at_robot = Placer::new(robot);
        if emb.has_fingers {
            for side in [1.0f32, -1.0] {
                for (c, half, a) in embodiment::finger_boxes(side, world.finger_opening_rad()) {
                    let centre = at_robot.place(c, 1.0);
                    let pose = Pose2 { xy: centre, angle_rad: robot.angle_rad + a };
                    self.rect(pose, half, colour::ROBOT, colour::ROBOT_OUTLINE, w * 0.6);
                }
            }
            let r = embodiment::ROBOT_RADIUS;
            self.disc(robot.xy, r, colour::ROBOT_OUTLINE);
            self.disc(robot.xy, r - w, colour::ROBOT);
        } else {
            self.rect(robot, emb.half_extents, colour::ROBOT, colour::ROBOT_OUTLINE, w);
        }
        // Both eye whites in one fill, then both pupils.
        let unit = std::mem::take(&mut self.unit_eye);
        let look = embodiment::EYE_RADIUS - embodiment::PUPIL_RADIUS;
        for (paint, r, dy) in
            [(colour::EYE, embodiment::EYE_RADIUS, 0.0), (colour::PUPIL, embodiment::PUPIL_RADIUS, 0.6 * look)]
        {
            let mut pb = self.builder.take().unwrap_or_default();
            for side in [1.0f32, -1.0] {
                let c = at_robot.place([side * emb.eye_xy[0], emb.eye_xy[1] + dy], 1.0);
                self.add_poly(&mut pb, &mut unit.iter().map(|p| [c[0] + r * p[0], c[1] + r * p[1]]));
            }
            self.paint(paint, pb);
        }
        self.unit_eye = unit;

        match &self.background {
            Some(bg) => out_rgb.copy_from_slice(&bg.rgb),
            None => rgba_to_rgb(self.pixmap.data(), out_rgb),
        }
        let data = self.pixmap.data();
        for r in &self.dirty {
            for y in r[1]..r[3] {
                let (a, b) = (y * size + r[0], y * size + r[2]);
                rgba_to_rgb(&data[a * 4..b * 4], &mut out_rgb[a * 3..b * 3]);
            }
        }
        Ok(())
    }
}

/// Opaque RGBA (premultiplied equals straight when alpha is 255) to packed RGB, four pixels at a
/// time through 32-bit words.
fn rgba_to_rgb(src: &[u8], dst: &mut [u8]) {
    let word = |b: &[u8]| u32::from_le_bytes([b[0], b[1], b[2], b[3]]);
    let mut src4 = src.chunks_exact(16);
    let mut dst4 = dst.chunks_exact_mut(12);
    for (s, d) in (&mut src4).zip(&mut dst4) {
        let (p0, p1, p2, p3) = (word(&s[0..4]), word(&s[4..8]), word(&s[8..12]), word(&s[12..16]));
        d[0..4].copy_from_slice(&((p0 & 0x00ff_ffff) | (p1 << 24)).to_le_bytes());
        d[4..8].copy_from_slice(&(((p1 >> 8) & 0xffff) | (p2 << 16)).to_le_bytes());
        d[8..12].copy_from_slice(&(((p2 >> 16) & 0xff) | (p3 << 8)).to_le_bytes());
    }
    for (s, d) in src4.remainder().chunks_exact(4).zip(dst4.into_remainder().chunks_exact_mut(3)) {
        d.copy_from_slice(&s[..3]);
    }
}

/// A pose with its rotation precomputed, to place many body-frame points.
#[derive(Clone, Copy)]
struct Placer {
    xy: [f32; 2],
    sin: f32,
    cos: f32,
}

impl Placer {
    fn new(pose: Pose2) -> Self {
        let (sin, cos) = pose.angle_rad.sin_cos();
        Self { xy: pose.xy, sin, cos }
    }

    /// A body-frame point scaled by `s` about the body origin, in the world frame.
    fn place(self, p: [f32; 2], s: f32) -> [f32; 2] {
        let (x, y) = (p[0] * s, p[1] * s);
        [self.xy[0] + self.cos * x - self.sin * y, self.xy[1] + self.sin * x + self.cos * y]
    }
}
