//! The rapier2d world: arena walls, the robot, debris, and X-MAGICAL's servos and floor friction.
//!
//! X-MAGICAL (pymunk) models the top-down floor with force-capped constraints to a static body;
//! here the same laws are applied to velocities once per sub-step, after rapier integrates and
//! resolves contacts, which reproduces pymunk's order (positions advance with the velocities of
//! the previous sub-step):
//! - debris: linear speed reduced by at most `1.5 * dt / m`, spin by at most `0.1 * dt / I`;
//! - robot: velocity moved towards the commanded one by at most `5 * dt / m`, yaw rate towards the
//!   commanded one by at most `1 * dt / I` (see [`crate::embodiment`]).
//!
//! The world is rebuilt on every reset, so an episode never depends on the one before it.

use crate::config::DebrisShape;
use crate::embodiment::{self, EmbodimentSpec};
use crate::layout::{EpisodeInit, ROBOT_START_XY};
use crate::shape;
use rapier2d::prelude::*;

/// Environment steps per simulated second (X-MAGICAL's fps).
pub const STEPS_PER_SECOND: u32 = 8;
/// Physics sub-steps per environment step.
pub const SUBSTEPS: u32 = 10;
/// Sub-step length in seconds.
pub const DT: f32 = 1.0 / (STEPS_PER_SECOND * SUBSTEPS) as f32;
/// Inner faces of the walls: the arena is `[-ARENA_HALF, ARENA_HALF]^2`.
pub const ARENA_HALF: f32 = 1.1;
/// Goal zone (a sensor box in X-MAGICAL): x in [-1.2, 1.2], y in [0.76, 1.16].
pub const GOAL_XYXY: [f32; 4] = [-1.2, 0.76, 1.2, 1.16];
/// Debris mass.
pub const DEBRIS_MASS: f32 = 0.01;
/// Debris floor friction: force cap of the translational damper.
pub const DEBRIS_FLOOR_FORCE: f32 = 1.5;
/// Debris floor friction: torque cap of the rotational damper.
pub const DEBRIS_FLOOR_TORQUE: f32 = 0.1;

/// Finger opening error below which the servo stops (rad).
const FINGER_SNAP_RAD: f32 = 1e-4;
/// Rest time after which a debris leaves the solver (rapier's default is 2 s).
const DEBRIS_SLEEP_S: f32 = 0.1;
const WALL_FRICTION: f32 = 0.8;
const DEBRIS_FRICTION: f32 = 0.5;
const ROBOT_FRICTION: f32 = 0.5;
const FINGER_FRICTION: f32 = 5.0;
const WALL_HALF_THICKNESS: f32 = 0.5;

const ROBOT_GROUP: Group = Group::GROUP_1;
const DEBRIS_GROUP: Group = Group::GROUP_2;
const WALL_GROUP: Group = Group::GROUP_3;

/// A pose in the world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose2 {
    /// Position (world units).
    pub xy: [f32; 2],
    /// Angle in radians, counter-clockwise; 0 = facing +y for the robot.
    pub angle_rad: f32,
}

/// The robot's command for one step, already clipped.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// Target forward speed (world units / s).
    pub speed: f32,
    /// Target yaw rate (rad / s).
    pub yaw_rate: f32,
    /// Target finger opening (rad), gripper only.
    pub finger_target_rad: f32,
}

/// The simulated world of one episode.
pub struct World {
    phys: PhysicsWorld,
    emb: EmbodimentSpec,
    robot: RigidBodyHandle,
    /// Gripper: [right, left], each the convex hull of its upper arm and forearm (which fills the
    /// elbow's small inner corner) in the finger frame: cheaper contacts than a compound.
    finger_colliders: Vec<ColliderHandle>,
    finger_opening_rad: f32,
    /// The opening the finger colliders are currently placed at.
    finger_collider_rad: f32,
    finger_rate: f32,
    debris: Vec<RigidBodyHandle>,
    debris_colliders: Vec<ColliderHandle>,
    debris_inertia: Vec<f32>,
}

fn collider_for(shape: DebrisShape) -> ColliderBuilder {
    match shape {
        DebrisShape::Circle => ColliderBuilder::ball(shape::DEBRIS_SIZE),
        _ => {
            let pieces: Vec<(Pose, SharedShape)> = shape::convex_pieces(shape)
                .into_iter()
                .filter_map(|poly| {
                    let pts: Vec<Vector> = poly.iter().map(|p| Vector::new(p[0], p[1])).collect();
                    SharedShape::convex_polyline(pts).map(|s| (Pose::IDENTITY, s))
                })
                .collect();
            if pieces.len() == 1 {
                ColliderBuilder::new(pieces[0].1.clone())
            } else {
                ColliderBuilder::compound(pieces)
            }
        }
    }
}

fn finger_pose(side: f32, opening_rad: f32) -> Pose {
    let (pivot, rot) = embodiment::finger_frame(side, opening_rad);
    Pose::new(Vector::new(pivot[0], pivot[1]), rot)
}

fn finger_shape(side: f32) -> SharedShape {
    let mut pts = Vec::with_capacity(8);
    for (c, half, a) in embodiment::finger_local_boxes(side) {
        let (s, co) = a.sin_cos();
        for (x, y) in [(-half[0], -half[1]), (half[0], -half[1]), (half[0], half[1]), (-half[0], half[1])] {
            pts.push(Vector::new(c[0] + co * x - s * y, c[1] + s * x + co * y));
        }
    }
    SharedShape::convex_hull(&pts).unwrap_or_else(|| SharedShape::ball(0.05))
}

impl World {
    /// Builds the world for an episode.
    pub fn new(emb: EmbodimentSpec, init: &EpisodeInit) -> Self {
        let integration_parameters =
            IntegrationParameters { dt: DT, num_solver_iterations: 1, ..IntegrationParameters::default() };
        let mut phys = PhysicsWorld { gravity: Vector::ZERO, integration_parameters, ..PhysicsWorld::default() };

        let groups = |m: Group, f: Group| InteractionGroups::new(m, f, InteractionTestMode::And);
        let ground = phys.bodies.insert(RigidBodyBuilder::fixed());
        let a = ARENA_HALF + WALL_HALF_THICKNESS;
        let long = ARENA_HALF + 2.0 * WALL_HALF_THICKNESS;
        for (x, y, hx, hy) in [
            (0.0, a, long, WALL_HALF_THICKNESS),
            (0.0, -a, long, WALL_HALF_THICKNESS),
            (a, 0.0, WALL_HALF_THICKNESS, long),
            (-a, 0.0, WALL_HALF_THICKNESS, long),
        ] {
            let c = ColliderBuilder::cuboid(hx, hy)
                .translation(Vector::new(x, y))
                .friction(WALL_FRICTION)
                .friction_combine_rule(CoefficientCombineRule::Multiply)
                .restitution(0.0)
                .collision_groups(groups(WALL_GROUP, ROBOT_GROUP | DEBRIS_GROUP));
            phys.colliders.insert_with_parent(c, ground, &mut phys.bodies);
        }

        let robot = phys.bodies.insert(
            RigidBodyBuilder::dynamic()
                .translation(Vector::new(ROBOT_START_XY[0], ROBOT_START_XY[1]))
                .can_sleep(false)
                .additional_mass_properties(MassProperties::new(Vector::ZERO, emb.mass, emb.inertia)),
        );
        let robot_groups = groups(ROBOT_GROUP, DEBRIS_GROUP | WALL_GROUP);
        let body = if emb.has_fingers {
            ColliderBuilder::ball(embodiment::ROBOT_RADIUS)
        } else {
            ColliderBuilder::cuboid(emb.half_extents[0], emb.half_extents[1])
        };
        let body = body
            .density(0.0)
            .friction(ROBOT_FRICTION)
            .friction_combine_rule(CoefficientCombineRule::Multiply)
            .restitution(0.0)
            .collision_groups(robot_groups);
        phys.colliders.insert_with_parent(body, robot, &mut phys.bodies);
        let mut finger_colliders = Vec::new();
        if emb.has_fingers {
            for side in [1.0f32, -1.0] {
                let c = ColliderBuilder::new(finger_shape(side))
                    .position(finger_pose(side, embodiment::FINGER_OPEN_RAD))
                    .density(0.0)
                    .friction(FINGER_FRICTION)
                    .friction_combine_rule(CoefficientCombineRule::Multiply)
                    .restitution(0.0)
                    .collision_groups(robot_groups);
                finger_colliders.push(phys.colliders.insert_with_parent(c, robot, &mut phys.bodies));
            }
        }

        let mut debris = Vec::with_capacity(init.debris.len());
        let mut debris_colliders = Vec::with_capacity(init.debris.len());
        let mut debris_inertia = Vec::with_capacity(init.debris.len());
        for d in &init.debris {
            let h = phys
                .bodies
                .insert(RigidBodyBuilder::dynamic().translation(Vector::new(d.xy[0], d.xy[1])).can_sleep(true));
            let c = collider_for(d.shape)
                .mass(DEBRIS_MASS)
                .friction(DEBRIS_FRICTION)
                .friction_combine_rule(CoefficientCombineRule::Multiply)
                .restitution(0.0)
                .collision_groups(groups(DEBRIS_GROUP, ROBOT_GROUP | DEBRIS_GROUP | WALL_GROUP));
            debris_colliders.push(phys.colliders.insert_with_parent(c, h, &mut phys.bodies));
            debris_inertia.push(phys.bodies[h].mass_properties().local_mprops.principal_inertia());
            // The floor stops a free debris within a sub-step, so it can leave the solver almost
            // at once; contact with anything awake wakes it again.
            phys.bodies[h].activation_mut().time_until_sleep = DEBRIS_SLEEP_S;
            debris.push(h);
        }

        Self {
            phys,
            emb,
            robot,
            finger_colliders,
            finger_opening_rad: embodiment::FINGER_OPEN_RAD,
            finger_collider_rad: embodiment::FINGER_OPEN_RAD,
            finger_rate: 0.0,
            debris,
            debris_colliders,
            debris_inertia,
        }
    }

    /// Advances one environment step (`SUBSTEPS` physics sub-steps) under a command.
    pub fn step(&mut self, cmd: Command) {
        for _ in 0..SUBSTEPS {
            if self.emb.has_fingers {
                self.move_fingers(cmd.finger_target_rad);
            }
            self.phys.step();
            self.apply_robot_servo(cmd);
            self.apply_debris_floor_friction();
        }
    }

    fn apply_robot_servo(&mut self, cmd: Command) {
        let rb = &mut self.phys.bodies[self.robot];
        let angle = rb.rotation().angle();
        let (s, c) = angle.sin_cos();
        // Body +y is the heading: R(angle) (0, speed).
        let target = Vector::new(-s * cmd.speed, c * cmd.speed);
        let v = rb.linvel();
        let dv = target - v;
        let cap = embodiment::DRIVE_FORCE * DT / self.emb.mass;
        let len = dv.length();
        let dv = if len > cap { dv * (cap / len) } else { dv };
        rb.set_linvel(v + dv, true);
        let w = rb.angvel();
        let cap_w = embodiment::TURN_TORQUE * DT / self.emb.inertia;
        rb.set_angvel(w + (cmd.yaw_rate - w).clamp(-cap_w, cap_w), true);
    }

    fn apply_debris_floor_friction(&mut self) {
        let cap_v = DEBRIS_FLOOR_FORCE * DT / DEBRIS_MASS;
        for (&h, &inertia) in self.debris.iter().zip(&self.debris_inertia) {
            let rb = &mut self.phys.bodies[h];
            if rb.is_sleeping() {
                continue;
            }
            let v = rb.linvel();
            let len = v.length();
            let nv = if len <= cap_v { Vector::ZERO } else { v * (1.0 - cap_v / len) };
            let w = rb.angvel();
            let cap_w = DEBRIS_FLOOR_TORQUE * DT / inertia;
            let nw = if w.abs() <= cap_w { 0.0 } else { w - w.signum() * cap_w };
            rb.set_linvel(nv, false);
            rb.set_angvel(nw, false);
        }
    }

    /// Finger servo: the opening advances with the previous rate (stalling against debris when
    /// closing), then the rate moves towards `FINGER_GAIN * error`, capped at `FINGER_MAX_RATE`.
    fn move_fingers(&mut self, target_rad: f32) {
        let closing = self.finger_rate < 0.0;
        let blocked = closing && self.fingers_touch_debris();
        if !blocked {
            self.finger_opening_rad =
                (self.finger_opening_rad + self.finger_rate * DT).clamp(0.0, embodiment::FINGER_OPEN_RAD);
        }
        let mut err = target_rad - self.finger_opening_rad;
        if err.abs() < FINGER_SNAP_RAD {
            // Arrived: stop instead of creeping geometrically for ever.
            self.finger_opening_rad = target_rad;
            err = 0.0;
        }
        self.finger_rate =
            (embodiment::FINGER_GAIN * err).clamp(-embodiment::FINGER_MAX_RATE, embodiment::FINGER_MAX_RATE);
        // Each collider move costs rapier a broad-phase update: only when the opening changed.
        if self.finger_opening_rad == self.finger_collider_rad {
            return;
        }
        self.finger_collider_rad = self.finger_opening_rad;
        for (&h, side) in self.finger_colliders.iter().zip([1.0f32, -1.0]) {
            if let Some(c) = self.phys.colliders.get_mut(h) {
                c.set_position_wrt_parent(finger_pose(side, self.finger_opening_rad));
            }
        }
    }

    fn fingers_touch_debris(&self) -> bool {
        self.finger_colliders.iter().any(|&f| {
            self.phys.narrow_phase.contact_pairs_with(f).any(|p| {
                p.has_any_active_contact()
                    && self.debris_colliders.iter().any(|&d| d == p.collider1 || d == p.collider2)
            })
        })
    }

    /// The robot's pose.
    pub fn robot_pose(&self) -> Pose2 {
        let rb = &self.phys.bodies[self.robot];
        let t = rb.translation();
        Pose2 { xy: [t.x, t.y], angle_rad: rb.rotation().angle() }
    }

    /// The robot's linear speed.
    pub fn robot_speed(&self) -> f32 {
        self.phys.bodies[self.robot].linvel().length()
    }

    /// Current finger opening in radians (0 closed, pi/8 open); the open value for sticks.
    pub fn finger_opening_rad(&self) -> f32 {
        self.finger_opening_rad
    }

    /// Pose of debris `i`.
    pub fn debris_pose(&self, i: usize) -> Pose2 {
        let rb = &self.phys.bodies[self.debris[i]];
        let t = rb.translation();
        Pose2 { xy: [t.x, t.y], angle_rad: rb.rotation().angle() }
    }

    /// Number of debris.
    pub fn num_debris(&self) -> usize {
        self.debris.len()
    }

    /// World-frame AABB `[x0, y0, x1, y1]` of debris `i`.
    pub fn debris_aabb(&self, i: usize) -> [f32; 4] {
        aabb_of(&self.phys.colliders[self.debris_colliders[i]])
    }

    /// World-frame AABB of the whole robot (body and fingers).
    pub fn robot_aabb(&self) -> [f32; 4] {
        let rb = &self.phys.bodies[self.robot];
        let mut out = [f32::INFINITY, f32::INFINITY, f32::NEG_INFINITY, f32::NEG_INFINITY];
        for &c in rb.colliders() {
            let a = aabb_of(&self.phys.colliders[c]);
            out = [out[0].min(a[0]), out[1].min(a[1]), out[2].max(a[2]), out[3].max(a[3])];
        }
        out
    }

    /// Every body's linear and angular velocity and position are finite.
    pub fn is_finite(&self) -> bool {
        self.phys.bodies.iter().all(|(_, b)| {
            let (t, v) = (b.translation(), b.linvel());
            t.x.is_finite() && t.y.is_finite() && v.x.is_finite() && v.y.is_finite() && b.angvel().is_finite()
        })
    }
}

/// The tight world-frame box of a collider. A compound's own AABB is its local box rotated and
/// boxed again (up to 40% too wide for a rotated star), so a compound is the union of its pieces'
/// boxes, each computed from its own vertices.
fn aabb_of(c: &Collider) -> [f32; 4] {
    let a = match c.shape().as_compound() {
        Some(compound) => compound
            .shapes()
            .iter()
            .map(|(piece_pose, piece)| piece.compute_aabb(&(*c.position() * *piece_pose)))
            .reduce(|a, b| a.merged(&b))
            .unwrap_or_else(|| c.compute_aabb()),
        None => c.compute_aabb(),
    };
    [a.mins.x, a.mins.y, a.maxs.x, a.maxs.y]
}
