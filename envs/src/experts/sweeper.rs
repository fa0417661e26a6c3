//! The expert: a small state machine over motion primitives.

use super::controller::{bearing, drive_to, segment_clear, turn_towards, wrap};
use crate::config::Embodiment;
use crate::env::SweepToGoalEnv;
use crate::world::Pose2;
use crate::EnvRng;
use serde::{Deserialize, Serialize};

/// How an expert varies its demonstrations.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ExpertConfig {
    /// Seed of the expert's own random stream (independent of the environment's).
    pub seed: u64,
    /// Amplitude of the uniform noise added to every drive command (the turn command gets the
    /// equivalent in yaw rate, 1/20 of it).
    pub action_noise: f32,
    /// Range of the per-episode speed scale (fraction of full speed).
    pub speed_range: [f32; 2],
    /// Random extra cost (world units) when choosing the next debris, so the order varies.
    pub order_noise: f32,
    /// Range of the random extra clearance (world units) when stopping below a debris.
    pub clearance_jitter: f32,
}

impl Default for ExpertConfig {
    fn default() -> Self {
        Self { seed: 0, action_noise: 0.1, speed_range: [0.9, 1.0], order_noise: 0.3, clearance_jitter: 0.04 }
    }
}

impl ExpertConfig {
    /// No randomness: full speed, nearest debris first, no noise.
    pub fn deterministic() -> Self {
        Self { seed: 0, action_noise: 0.0, speed_range: [1.0, 1.0], order_noise: 0.0, clearance_jitter: 0.0 }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    Choose,
    Approach {
        aim: [f32; 2],
        via: Option<[f32; 2]>,
    },
    Face {
        aim: [f32; 2],
        last_angle: f32,
        stalled: u32,
    },
    Push {
        aim_x: f32,
        grasped: bool,
    },
    /// Gripper: go for the target along the straight line to it, claw open, first backing off
    /// to a point from which it lies ahead.
    Grab {
        go: bool,
    },
    Retreat {
        until_y: f32,
        steps: u32,
    },
}

/// A scripted demonstrator for any embodiment. Call [`Expert::reset`] after every environment
/// reset and [`Expert::act`] before every step.
#[derive(Debug, Clone)]
pub struct Expert {
    cfg: ExpertConfig,
    rng: EnvRng,
    speed: f32,
    clearance: f32,
    phase: Phase,
    /// The debris being pushed (None: all remaining ones, the long stick's sweep).
    target: Option<usize>,
    /// A second debris pushed together with `target` (the medium stick takes two neighbours).
    partner: Option<usize>,
}

/// Debris height above which the gripper opens its claw while still pushing.
const RELEASE_Y: f32 = 0.62;

/// Geometry the expert plans with.
struct Body {
    /// Half-width of the pushing face (the claw's inner half-gap for the gripper).
    half_face: f32,
    /// Distance from the robot's centre to a pushed debris' centre.
    front: f32,
    /// Farthest point of the robot from its centre (what sweeps around when it turns).
    reach: f32,
}

fn body_of(env: &SweepToGoalEnv) -> Body {
    let e = env.embodiment();
    match e.embodiment {
        Embodiment::Gripper => Body { half_face: 0.07, front: 0.31, reach: 0.38 },
        _ => Body { half_face: e.half_extents[0], front: e.half_extents[1] + 0.11, reach: e.half_extents[0] },
    }
}

/// Largest |x| at which the robot can turn in place without touching a wall.
fn x_limit(body: &Body) -> f32 {
    (crate::world::ARENA_HALF - body.reach - 0.03).max(0.0)
}

/// Whether a debris at robot-frame `l` sits in the gripper's claw.
fn in_claw(l: [f32; 2]) -> bool {
    (0.18..0.42).contains(&l[1]) && l[0].abs() < 0.08
}

/// Where the gripper carries a debris now at `x` to: along a side wall rather than into it, and
/// beside the debris already in the goal rather than onto them (the pair would jam below the top
/// wall, short of the goal line).
fn carry_x(env: &SweepToGoalEnv, x: f32) -> f32 {
    const LIM: f32 = 0.8;
    const GAP: f32 = 0.34;
    let mut x = x.clamp(-LIM, LIM);
    for g in (0..env.spec().num_debris).filter(|&i| env.debris_in_goal(i)).map(|i| env.debris_pose(i).xy[0]) {
        if (g - x).abs() < GAP {
            let left = g - GAP >= -LIM && (x < g || g + GAP > LIM);
            x = if left { g - GAP } else { g + GAP };
        }
    }
    x
}

/// Largest angle from straight up at which the gripper drives at a debris: steeper approaches
/// sweep the claw over the debris' row neighbours and leave a long turn to carry it up.
const GRAB_MAX_ANGLE: f32 = 0.9;

/// Robot-frame coordinates of a world point: (lateral, forward).
fn local(robot: Pose2, p: [f32; 2]) -> [f32; 2] {
    let (s, c) = robot.angle_rad.sin_cos();
    let (dx, dy) = (p[0] - robot.xy[0], p[1] - robot.xy[1]);
    [c * dx + s * dy, -s * dx + c * dy]
}

impl Expert {
    /// A new expert.
    pub fn new(cfg: ExpertConfig) -> Self {
        let mut e = Self {
            cfg,
            rng: EnvRng::seed(cfg.seed),
            speed: 1.0,
            clearance: 0.0,
            phase: Phase::Choose,
            target: None,
            partner: None,
        };
        e.reset();
        e
    }

    /// Starts a new demonstration: draws this episode's pace and offsets.
    pub fn reset(&mut self) {
        let [lo, hi] = self.cfg.speed_range;
        self.speed = self.rng.uniform(lo, hi.max(lo) + f32::EPSILON).min(hi.max(lo));
        self.clearance = self.rng.uniform(0.0, self.cfg.clearance_jitter + f32::EPSILON);
        self.phase = Phase::Choose;
        self.target = None;
        self.partner = None;
    }

    /// Where the pushed load is: mean x and lowest y of the target and its partner.
    fn load_xy(&self, env: &SweepToGoalEnv) -> Option<[f32; 2]> {
        let t = env.debris_pose(self.target?).xy;
        Some(match self.partner {
            Some(p) => {
                let p = env.debris_pose(p).xy;
                [(t[0] + p[0]) / 2.0, t[1].min(p[1])]
            }
            None => t,
        })
    }

    /// Every debris still outside the goal, targets or not: what paths must steer around.
    fn obstacles(env: &SweepToGoalEnv) -> Vec<usize> {
        (0..env.spec().num_debris).filter(|&i| !env.debris_in_goal(i)).collect()
    }

    fn remaining(env: &SweepToGoalEnv) -> impl Iterator<Item = usize> + '_ {
        (0..env.spec().num_debris).filter(move |&i| env.episode().debris[i].is_target && !env.debris_in_goal(i))
    }

    /// The current phase, for debugging and tests.
    pub fn phase_name(&self) -> String {
        format!("{:?} target {:?} partner {:?}", self.phase, self.target, self.partner)
    }

    /// The action for the current state, written into `out` (length `spec().action_dim`).
    pub fn act(&mut self, env: &SweepToGoalEnv, out: &mut [f32]) {
        let robot = env.robot_pose();
        let body = body_of(env);
        let long = env.config().embodiment == Embodiment::LongStick;
        let gripper = env.config().embodiment == Embodiment::Gripper;
        let max_speed = 0.8 * self.speed;
        let stand_off = body.front + 0.12 + self.clearance;
        let mut drive = [0.0f32, 0.0];
        let mut grip = -1.0f32;
        // At most a few phase changes per step; each arm either acts or moves on.
        for _ in 0..4 {
            match self.phase {
                Phase::Choose => {
                    let rem: Vec<usize> = Self::remaining(env).collect();
                    if rem.is_empty() {
                        drive = [0.0, 0.0];
                        break;
                    }
                    if gripper {
                        let unit = self.plan_first(env, &rem, robot, &body, body.front);
                        self.target = Some(unit[0]);
                        self.partner = None;
                        self.phase = Phase::Grab { go: false };
                        continue;
                    }
                    let aim = if long {
                        self.target = None;
                        self.partner = None;
                        sweep_aim(env, &rem, robot, stand_off)
                    } else {
                        let unit = self.plan_first(env, &rem, robot, &body, stand_off);
                        self.target = Some(unit[0]);
                        self.partner = unit.get(1).copied();
                        let d = self.load_xy(env).unwrap_or(robot.xy);
                        [d[0].clamp(-x_limit(&body), x_limit(&body)), d[1] - stand_off]
                    };
                    // The long stick cannot turn far anywhere near a wall: it only steers.
                    let via =
                        if long { None } else { self.lane_waypoint(env, robot, aim, &body, &Self::obstacles(env)) };
                    self.phase = Phase::Approach { aim, via };
                }
                Phase::Approach { aim, via } => {
                    // Keep the aim on the (possibly nudged) debris.
                    let aim = match self.load_xy(env) {
                        Some(d) => [d[0].clamp(-x_limit(&body), x_limit(&body)), d[1] - stand_off],
                        None => aim,
                    };
                    if let Some(v) = via {
                        let (a, dist) = drive_to(robot, v, max_speed, !long);
                        if dist < 0.1 {
                            self.phase = Phase::Approach { aim, via: None };
                            continue;
                        }
                        drive = a;
                        break;
                    }
                    // Sticks: push straight away once the debris sits on the face and the robot
                    // roughly faces the goal, instead of stopping to square up.
                    let single = self.partner.is_none();
                    if let Some(d) = self.load_xy(env).filter(|_| single) {
                        let l = local(robot, d);
                        let facing = wrap(-robot.angle_rad).abs() < 0.7;
                        if facing && l[1] > 0.0 && l[1] < body.front + 0.3 && l[0].abs() < body.half_face * 0.8 {
                            self.phase = Phase::Push { aim_x: aim[0], grasped: false };
                            continue;
                        }
                    }
                    // From below, follow the vertical line through the staging point (pure
                    // pursuit with a short look-ahead), so the robot arrives already facing up.
                    let below = robot.xy[1] < aim[1] - 0.05;
                    let (a, dist) = if below && !long {
                        let dx = (aim[0] - robot.xy[0]).abs();
                        let carrot = [aim[0], aim[1].min(robot.xy[1] + 0.2 + 0.5 * dx)];
                        let (a, _) = drive_to(robot, carrot, max_speed, false);
                        (a, (aim[0] - robot.xy[0]).hypot(aim[1] - robot.xy[1]))
                    } else {
                        drive_to(robot, aim, max_speed, !long)
                    };
                    // Close enough, or close and badly oriented: turn in place and push from here.
                    if dist < 0.06 || (dist < 0.15 && a[0].abs() < 0.05) {
                        self.phase = Phase::Face { aim, last_angle: robot.angle_rad, stalled: 0 };
                        continue;
                    }
                    drive = a;
                    break;
                }
                Phase::Grab { go } => {
                    let Some(t) = self.target.filter(|&t| !env.debris_in_goal(t)) else {
                        self.phase = Phase::Choose;
                        continue;
                    };
                    let d = env.debris_pose(t).xy;
                    if in_claw(local(robot, d)) {
                        self.phase = Phase::Push { aim_x: d[0], grasped: false };
                        continue;
                    }
                    // Still closed around the debris just delivered: open before moving off.
                    if env.finger_width() < 0.6 {
                        drive = [0.0, 0.0];
                        break;
                    }
                    let (a, go) = self.grab_drive(env, robot, &body, t, max_speed, go);
                    drive = a;
                    self.phase = Phase::Grab { go };
                    break;
                }
                Phase::Face { aim, last_angle, stalled } => {
                    let err = wrap(-robot.angle_rad);
                    // Pushing steers as it goes: start once roughly facing the goal.
                    let ready = if env.config().embodiment == Embodiment::Gripper { 0.2 } else { 0.3 };
                    if err.abs() < ready {
                        self.phase = Phase::Push { aim_x: aim[0], grasped: false };
                        continue;
                    }
                    // Blocked while turning (a debris or the wall): back off and plan again.
                    let stalled = if wrap(robot.angle_rad - last_angle).abs() < 0.03 { stalled + 1 } else { 0 };
                    if stalled >= 3 {
                        self.phase = Phase::Retreat { until_y: f32::NEG_INFINITY, steps: 2 };
                        continue;
                    }
                    drive = [0.0, turn_towards(err)];
                    self.phase = Phase::Face { aim, last_angle: robot.angle_rad, stalled };
                    break;
                }
                Phase::Push { aim_x, grasped } => {
                    let rem: Vec<usize> = Self::remaining(env).collect();
                    // Of a pair, one may arrive first: push on with the other.
                    if let (Some(t), Some(p)) = (self.target, self.partner) {
                        if !rem.contains(&t) || !rem.contains(&p) {
                            self.partner = None;
                            self.target = Some(if rem.contains(&t) { t } else { p });
                        }
                    }
                    let done = match self.target {
                        Some(t) => !rem.contains(&t),
                        // The sweep goes on until the row is in or the stick is against the
                        // top wall (nothing moves any more).
                        None => rem.is_empty() || (robot.xy[1] > 0.7 && env.robot_speed() < 0.05),
                    };
                    if done {
                        // The gripper backs off on its way to the next debris (see `grab_drive`).
                        self.phase = if gripper {
                            Phase::Choose
                        } else {
                            let until_y = self.lane_y(env, &Self::obstacles(env), &body, stand_off);
                            Phase::Retreat { until_y, steps: 12 }
                        };
                        continue;
                    }
                    let (x, grasped) = match self.target {
                        Some(t) => {
                            let d = env.debris_pose(t).xy;
                            let l = local(robot, d);
                            // A debris against a side wall is pushed from the side the robot can reach.
                            let wall_slack = (d[0].abs() - x_limit(&body)).max(0.0) + 0.05;
                            let off = |l: [f32; 2]| {
                                l[1] < 0.0 || l[0].abs() > body.half_face + wall_slack || l[1] > body.front + 0.35
                            };
                            // A pair that splits: push on with whichever is still on the face.
                            if let Some(p) = self.partner {
                                let p_off = off(local(robot, env.debris_pose(p).xy));
                                if p_off || off(l) {
                                    self.partner = None;
                                    if !p_off {
                                        self.target = Some(p);
                                    }
                                    continue;
                                }
                            }
                            let lost = off(l);
                            let d = self.load_xy(env).unwrap_or(d);
                            if lost && !grasped {
                                self.phase = Phase::Choose;
                                continue;
                            }
                            (d[0], grasped || (gripper && in_claw(l)))
                        }
                        None => (aim_x, false),
                    };
                    // Carry it, and let go just before it is in: the open claw still cups it on
                    // the last stretch, and no time is lost opening at the top.
                    let near = self.load_xy(env).is_some_and(|d| d[1] > RELEASE_Y);
                    if grasped && !near {
                        grip = 1.0;
                    }
                    let x = if gripper { carry_x(env, x) } else { x };
                    let heading = bearing(x - robot.xy[0], 1.05 - robot.xy[1]);
                    let err = wrap(heading - robot.angle_rad);
                    // An off-centre load twists the long stick: slow down until it is square again.
                    let k = if long { 6 } else { 1 };
                    drive = [max_speed * err.cos().max(0.0).powi(k), turn_towards(err)];
                    self.phase = Phase::Push { aim_x, grasped };
                    break;
                }
                Phase::Retreat { until_y, steps } => {
                    let rem: Vec<usize> = Self::remaining(env).collect();
                    let free = !long
                        && until_y.is_finite()
                        && self.can_leave(env, robot, &body, &rem, &Self::obstacles(env), stand_off);
                    if steps == 0 || robot.xy[1] <= until_y || free {
                        self.phase = Phase::Choose;
                        continue;
                    }
                    // Straight back down the lane the pushed debris cleared.
                    let err = wrap(-robot.angle_rad);
                    drive = [-max_speed, turn_towards(err)];
                    self.phase = Phase::Retreat { until_y, steps: steps - 1 };
                    break;
                }
            }
        }
        let n = self.cfg.action_noise;
        if n > 0.0 && drive != [0.0, 0.0] {
            drive[0] += self.rng.uniform(-n, n);
            // Turning saturates at |a1| = 1/16 (40 rad/s per unit, capped at 2.5 rad/s): the same
            // noise in rad/s as on the drive in units of full speed is 1/20 of it.
            drive[1] += self.rng.uniform(-n, n) / 20.0;
        }
        out[0] = drive[0].clamp(-1.0, 1.0);
        out[1] = drive[1].clamp(-1.0, 1.0);
        if out.len() > 2 {
            out[2] = grip;
        }
    }

    /// The gripper's drive towards target `t` and whether it is now going straight for it: once
    /// the target lies ahead within [`GRAB_MAX_ANGLE`] of straight up, nothing else is in the way
    /// and the claw can turn to it without touching anything, straight at it; until then, to a
    /// staging point below it on the robot's side, from which it does (straight back while even
    /// that way is blocked).
    fn grab_drive(
        &self,
        env: &SweepToGoalEnv,
        robot: Pose2,
        body: &Body,
        t: usize,
        max_speed: f32,
        go: bool,
    ) -> ([f32; 2], bool) {
        let d = env.debris_pose(t).xy;
        let others: Vec<[f32; 2]> =
            (0..env.spec().num_debris).filter(|&i| i != t).map(|i| env.debris_pose(i).xy).collect();
        let (dx, dy) = (d[0] - robot.xy[0], d[1] - robot.xy[1]);
        let dist = dx.hypot(dy);
        let corridor = crate::embodiment::ROBOT_RADIUS + crate::shape::STAR_OUTER_RADIUS + 0.02;
        let reach = body.reach + crate::shape::STAR_OUTER_RADIUS + 0.02;
        let err = wrap(bearing(dx, dy) - robot.angle_rad);
        let stop = [d[0] - dx / dist.max(1e-6) * 0.3, d[1] - dy / dist.max(1e-6) * 0.3];
        let clear = segment_clear(robot.xy, stop, others.iter().copied(), corridor);
        // A debris near a side wall is taken from (nearly) straight below: pushed from the side,
        // it would jam against the wall.
        let side = if dx > 0.0 { -1.0 } else { 1.0 };
        let max_angle = if d[0].abs() > 0.65 && side * d[0] < 0.0 { 0.3 } else { GRAB_MAX_ANGLE };
        let upward = dy > 0.0 && dx.abs() <= dy * max_angle.tan() + 0.05;
        // Turning in place swings the claw: nothing may be within its reach on the way round
        // (the claw is about 0.6 rad wide on either side of the heading).
        let free = |p: &[f32; 2]| {
            let q = wrap(bearing(p[0] - robot.xy[0], p[1] - robot.xy[1]) - robot.angle_rad);
            (p[0] - robot.xy[0]).hypot(p[1] - robot.xy[1]) > reach || q < err.min(0.0) - 0.6 || q > err.max(0.0) + 0.6
        };
        let can_turn = err.abs() < 0.25 || (dist > reach && others.iter().all(free));
        if (go && dy > 0.0 && err.abs() < 1.2) || (upward && clear && can_turn) {
            let (a, _) = drive_to(robot, d, max_speed, false);
            return (a, true);
        }
        // The staging point: on the robot's side, just beyond the claw's reach.
        let l = reach + 0.02 + self.clearance;
        let phi = max_angle.min((dx.abs() / l).min(1.0).asin()) * 0.9;
        let lim = crate::world::ARENA_HALF - 0.25;
        let s = [(d[0] + side * l * phi.sin()).clamp(-lim, lim), (d[1] - l * phi.cos()).max(-lim)];
        let mut all = others.clone();
        all.push(d);
        if segment_clear(robot.xy, s, all.iter().copied(), corridor) {
            let (a, _) = drive_to(robot, s, max_speed, true);
            return (a, false);
        }
        // Blocked: straight back, squaring up.
        ([-max_speed, turn_towards(wrap(-robot.angle_rad))], false)
    }

    /// The debris to push next (one, or two neighbours the medium stick takes at once): the start
    /// of the plan with the least travel between staging points, each push ending at the top of
    /// its lane, over every grouping and order of up to six remaining debris (nearest first
    /// beyond). Random extra costs per plan vary the choice.
    fn plan_first(
        &mut self,
        env: &SweepToGoalEnv,
        rem: &[usize],
        robot: Pose2,
        body: &Body,
        stand_off: f32,
    ) -> Vec<usize> {
        let lim = x_limit(body);
        let xy: Vec<[f32; 2]> = rem.iter().map(|&i| env.debris_pose(i).xy).collect();
        let stage = |u: &[usize]| {
            let x = u.iter().map(|&k| xy[k][0]).sum::<f32>() / u.len() as f32;
            let y = u.iter().map(|&k| xy[k][1]).fold(f32::INFINITY, f32::min);
            [x.clamp(-lim, lim), y - stand_off]
        };
        let top = crate::world::GOAL_XYXY[1] - body.front;
        let dist = |a: [f32; 2], b: [f32; 2]| (a[0] - b[0]).hypot(a[1] - b[1]);
        let noise = self.cfg.order_noise + f32::EPSILON;
        let n = rem.len();
        if n > 6 {
            let mut best = (f32::INFINITY, 0);
            for k in 0..n {
                let c = dist(robot.xy, stage(&[k])) + self.rng.uniform(0.0, noise);
                if c < best.0 {
                    best = (c, k);
                }
            }
            return vec![rem[best.1]];
        }
        // Two debris fit on the face side by side when both centres stay well inside it.
        let pair_span = 2.0 * body.half_face - 0.1;
        let pairs = env.config().embodiment == Embodiment::MediumStick;
        let fits =
            |a: usize, b: usize| pairs && (xy[a][0] - xy[b][0]).abs() <= pair_span && (xy[a][1] - xy[b][1]).abs() < 0.1;
        let mut groupings: Vec<Vec<Vec<usize>>> = vec![];
        group(&(0..n).collect::<Vec<_>>(), &fits, &mut vec![], &mut groupings);
        let mut best = (f32::INFINITY, vec![0]);
        for units in groupings {
            let stages: Vec<[f32; 2]> = units.iter().map(|u| stage(u)).collect();
            let mut order: Vec<usize> = (0..units.len()).collect();
            permute(&mut order, 0, &mut |o| {
                // Every push and turn-around costs about a lane's length of travel.
                let (mut pos, mut c) = (robot.xy, 1.0 * o.len() as f32);
                for &k in o {
                    c += dist(pos, stages[k]);
                    pos = [stages[k][0], top];
                }
                c += self.rng.uniform(0.0, noise);
                if c < best.0 {
                    best = (c, units[o[0]].clone());
                }
            });
        }
        best.1.iter().map(|&k| rem[k]).collect()
    }

    /// Whether the robot, backing out of a lane, can stop and head for some remaining debris:
    /// it can turn in place without touching any, is no higher than the staging points, and has a
    /// clear straight path to the staging point of at least one.
    fn can_leave(
        &self,
        env: &SweepToGoalEnv,
        robot: Pose2,
        body: &Body,
        rem: &[usize],
        obst: &[usize],
        stand_off: f32,
    ) -> bool {
        let pts: Vec<[f32; 2]> = obst.iter().map(|&i| env.debris_pose(i).xy).collect();
        let lowest = pts.iter().map(|d| d[1]).fold(f32::INFINITY, f32::min);
        if robot.xy[1] > lowest - stand_off + 0.3 {
            return false;
        }
        let r = body.reach + crate::shape::STAR_OUTER_RADIUS;
        pts.iter().enumerate().filter(|&(k, _)| rem.contains(&obst[k])).any(|(k, d)| {
            let aim = [d[0].clamp(-x_limit(body), x_limit(body)), d[1] - stand_off];
            let others = || pts.iter().enumerate().filter(move |&(j, _)| j != k).map(|(_, p)| *p);
            match v_vertex(robot.xy, aim) {
                Some(v) => segment_clear(robot.xy, v, pts.iter().copied(), r) && segment_clear(v, aim, others(), r),
                None => segment_clear(robot.xy, aim, others(), r),
            }
        })
    }

    /// The height of the lane below the remaining debris in which the robot can move sideways
    /// (and turn) without touching them.
    fn lane_y(&self, env: &SweepToGoalEnv, rem: &[usize], body: &Body, stand_off: f32) -> f32 {
        let lowest = rem.iter().map(|&i| env.debris_pose(i).xy[1]).fold(f32::INFINITY, f32::min);
        if !lowest.is_finite() {
            return f32::NEG_INFINITY;
        }
        let clear = (body.reach + crate::shape::STAR_OUTER_RADIUS - 0.06).max(stand_off);
        (lowest - clear).max(-crate::world::ARENA_HALF + body.reach + 0.05)
    }

    /// Where to go first when the staging point is not straight ahead: into the lane below the
    /// debris, level with the staging point.
    fn lane_waypoint(
        &self,
        env: &SweepToGoalEnv,
        robot: Pose2,
        aim: [f32; 2],
        body: &Body,
        rem: &[usize],
    ) -> Option<[f32; 2]> {
        let others: Vec<[f32; 2]> = rem
            .iter()
            .filter(|&&i| Some(i) != self.target && Some(i) != self.partner)
            .map(|&i| env.debris_pose(i).xy)
            .collect();
        let r = body.reach + crate::shape::STAR_OUTER_RADIUS;
        let below = robot.xy[1] < aim[1] + 0.05;
        if (robot.xy[0] - aim[0]).abs() < 0.1 || (below && segment_clear(robot.xy, aim, others.iter().copied(), r)) {
            return None;
        }
        let v = v_vertex(robot.xy, aim)?;
        let all: Vec<[f32; 2]> = rem.iter().map(|&i| env.debris_pose(i).xy).collect();
        if segment_clear(robot.xy, v, all.iter().copied(), r) {
            return Some(v);
        }
        // Fall back to the lane below every debris.
        let lane = self.lane_y(env, rem, body, aim[1]).min(aim[1]);
        Some([aim[0], lane.min(robot.xy[1].max(lane))])
    }
}

/// Every way to split `items` into singles and pairs that `fits`, appended to `out`.
fn group(
    items: &[usize],
    fits: &impl Fn(usize, usize) -> bool,
    cur: &mut Vec<Vec<usize>>,
    out: &mut Vec<Vec<Vec<usize>>>,
) {
    let Some((&first, rest)) = items.split_first() else {
        out.push(cur.clone());
        return;
    };
    cur.push(vec![first]);
    group(rest, fits, cur, out);
    cur.pop();
    for (j, &other) in rest.iter().enumerate() {
        if fits(first, other) {
            let left: Vec<usize> = rest.iter().enumerate().filter(|&(k, _)| k != j).map(|(_, &x)| x).collect();
            cur.push(vec![first, other]);
            group(&left, fits, cur, out);
            cur.pop();
        }
    }
}

/// Calls `f` on every ordering of `v[k..]` (Heap-style swaps, `v` restored afterwards).
fn permute(v: &mut [usize], k: usize, f: &mut impl FnMut(&[usize])) {
    if k + 1 >= v.len() {
        f(v);
        return;
    }
    for i in k..v.len() {
        v.swap(k, i);
        permute(v, k + 1, f);
        v.swap(k, i);
    }
}

/// Where a lane change from `from` (backing down) to `aim` (driving up) turns: just below the
/// staging point, so the robot backs diagonally into the new lane and only straightens up on the
/// short way up to it (a V with its vertex halfway wasted a deep dip and an 80-degree turn).
/// None when no lane change.
fn v_vertex(from: [f32; 2], aim: [f32; 2]) -> Option<[f32; 2]> {
    let dx = aim[0] - from[0];
    if dx.abs() < 0.1 {
        return None;
    }
    Some([aim[0], (aim[1] - 0.2).max(-crate::world::ARENA_HALF + 0.35)])
}

/// The long stick's staging point: under the lowest remaining debris, at the x closest to its
/// own that keeps every remaining debris on the stick (or the middle of their span if none does).
fn sweep_aim(env: &SweepToGoalEnv, rem: &[usize], robot: Pose2, stand_off: f32) -> [f32; 2] {
    let half = env.embodiment().half_extents[0];
    let xs: Vec<f32> = rem.iter().map(|&i| env.debris_pose(i).xy[0]).collect();
    let ymin = rem.iter().map(|&i| env.debris_pose(i).xy[1]).fold(f32::INFINITY, f32::min);
    let (lo_x, hi_x) = xs.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)));
    let margin = 0.15;
    let (lo, hi) = (hi_x - half + margin, lo_x + half - margin);
    // Load the stick as evenly as the walls allow: centre on the debris, within the coverage range.
    let _ = robot;
    let centre = xs.iter().sum::<f32>() / xs.len() as f32;
    let x = if lo <= hi { centre.clamp(lo, hi) } else { (lo_x + hi_x) / 2.0 };
    let lim = crate::world::ARENA_HALF - half - 0.03;
    [x.clamp(-lim, lim), ymin - stand_off]
}
