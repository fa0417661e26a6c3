//! Allocentric RGB rendering with tiny-skia, in X-MAGICAL's look.
//!
//! The camera shows `[-VIEW_HALF, VIEW_HALF]^2` (the arena zoomed out by 1.02), y up. Draw order:
//! background, floor, goal, debris, fingers, robot body, eyes. No anti-aliasing, as in the
//! original; every outlined shape is drawn as its outline colour and then its fill colour inset by
//! the outline width (`max(1, round(size / 192))` px, 2 px at 384). Eyes look along the heading;
//! X-MAGICAL's pupils also lag the body's rotation, which is not reproduced.

use crate::colour::{self, Rgb};
use crate::config::DebrisShape;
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
}

impl std::fmt::Debug for Renderer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Renderer")
            .field("size", &self.size)
            .finish()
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
        let outlines: [Vec<[f32; 2]>; 6] =
            std::array::from_fn(|i| shape::outline(DebrisShape::ALL[i]));
        let inradii: [f32; 6] = std::array::from_fn(|i| inradius(DebrisShape::ALL[i]));
        Ok(Self {
            size,
            pixmap,
            builder: Some(PathBuilder::new()),
            outlines,
            inradii,
        })
    }

    /// The frame size in pixels.
    pub fn size(&self) -> u32 {
        self.size
    }

    fn fill(&mut self, colour: Rgb, pts: &mut dyn Iterator<Item = [f32; 2]>) {
        let mut pb = self.builder.take().unwrap_or_default();
        let mut first = true;
        for [x, y] in pts {
            let (px, py) = world_to_px(x, y, self.size);
            if first {
                pb.move_to(px, py);
                first = false;
            } else {
                pb.line_to(px, py);
            }
        }
        pb.close();
        let mut paint = Paint {
            anti_alias: false,
            ..Paint::default()
        };
        paint.set_color_rgba8(colour[0], colour[1], colour[2], 255);
        match pb.finish() {
            Some(path) => {
                self.pixmap.fill_path(
                    &path,
                    &paint,
                    FillRule::Winding,
                    Transform::identity(),
                    None,
                );
                self.builder = Some(Path::clear(path));
            }
            None => self.builder = Some(PathBuilder::new()),
        }
    }

    /// A rectangle with half extents `half` at `pose`, outlined.
    fn rect(&mut self, pose: Pose2, half: [f32; 2], fill: Rgb, outline: Rgb, w: f32) {
        for (c, inset) in [(outline, 0.0), (fill, w)] {
            let (hx, hy) = ((half[0] - inset).max(0.0), (half[1] - inset).max(0.0));
            let corners = [[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]];
            self.fill(c, &mut corners.iter().map(|&p| place(pose, p, 1.0)));
        }
    }

    fn disc(&mut self, centre: [f32; 2], r: f32, segments: usize, colour: Rgb) {
        let pose = Pose2 {
            xy: centre,
            angle_rad: 0.0,
        };
        self.fill(
            colour,
            &mut (0..segments).map(|i| {
                let a = std::f32::consts::TAU * i as f32 / segments as f32;
                place(pose, [r * a.cos(), r * a.sin()], 1.0)
            }),
        );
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
            return Err(EnvError::BufferSize {
                what: "frame",
                expected: n,
                got: out_rgb.len(),
            });
        }
        let w_px = ((self.size as f32 / 192.0).round()).max(1.0);
        let w = w_px * 2.0 * VIEW_HALF / self.size as f32;
        let bg = colour::BACKGROUND;
        self.pixmap
            .fill(tiny_skia::Color::from_rgba8(bg[0], bg[1], bg[2], 255));
        let origin = Pose2 {
            xy: [0.0, 0.0],
            angle_rad: 0.0,
        };
        self.rect(
            origin,
            [ARENA_HALF, ARENA_HALF],
            colour::FLOOR,
            colour::FLOOR_OUTLINE,
            w * 0.5,
        );

        let (gf, go) = colour::goal(init.goal_colour);
        let gy = (GOAL_XYXY[1] + ARENA_HALF) / 2.0;
        let goal_pose = Pose2 {
            xy: [0.0, gy],
            angle_rad: 0.0,
        };
        self.rect(
            goal_pose,
            [ARENA_HALF, (ARENA_HALF - GOAL_XYXY[1]) / 2.0],
            gf,
            go,
            w,
        );

        for (i, d) in init.debris.iter().enumerate() {
            let pose = world.debris_pose(i);
            let (fill, line) = colour::debris(d.colour);
            let k = shape_index(d.shape);
            let scale_in = ((self.inradii[k] - w) / self.inradii[k]).max(0.0);
            let outline = std::mem::take(&mut self.outlines[k]);
            for (c, s) in [(line, 1.0), (fill, scale_in)] {
                self.fill(c, &mut outline.iter().map(|&p| place(pose, p, s)));
            }
            self.outlines[k] = outline;
        }

        let robot = world.robot_pose();
        if emb.has_fingers {
            for side in [1.0f32, -1.0] {
                for (c, half, a) in embodiment::finger_boxes(side, world.finger_opening_rad()) {
                    let centre = place(robot, c, 1.0);
                    let pose = Pose2 {
                        xy: centre,
                        angle_rad: robot.angle_rad + a,
                    };
                    self.rect(pose, half, colour::ROBOT, colour::ROBOT_OUTLINE, w * 0.6);
                }
            }
            let r = embodiment::ROBOT_RADIUS;
            self.disc(robot.xy, r, shape::CIRCLE_SEGMENTS, colour::ROBOT_OUTLINE);
            self.disc(robot.xy, r - w, shape::CIRCLE_SEGMENTS, colour::ROBOT);
        } else {
            self.rect(
                robot,
                emb.half_extents,
                colour::ROBOT,
                colour::ROBOT_OUTLINE,
                w,
            );
        }
        for side in [1.0f32, -1.0] {
            let eye = place(robot, [side * emb.eye_xy[0], emb.eye_xy[1]], 1.0);
            self.disc(eye, embodiment::EYE_RADIUS, EYE_SEGMENTS, colour::EYE);
            let look = embodiment::EYE_RADIUS - embodiment::PUPIL_RADIUS;
            let pupil = place(
                robot,
                [side * emb.eye_xy[0], emb.eye_xy[1] + 0.6 * look],
                1.0,
            );
            self.disc(pupil, embodiment::PUPIL_RADIUS, EYE_SEGMENTS, colour::PUPIL);
        }

        // Opaque RGBA (premultiplied = straight) to RGB.
        for (dst, src) in out_rgb
            .chunks_exact_mut(3)
            .zip(self.pixmap.data().chunks_exact(4))
        {
            dst.copy_from_slice(&src[..3]);
        }
        Ok(())
    }
}

/// A body-frame point scaled by `s` about the body origin, placed at `pose`.
fn place(pose: Pose2, p: [f32; 2], s: f32) -> [f32; 2] {
    let (sn, c) = pose.angle_rad.sin_cos();
    let (x, y) = (p[0] * s, p[1] * s);
    [pose.xy[0] + c * x - sn * y, pose.xy[1] + sn * x + c * y]
}
