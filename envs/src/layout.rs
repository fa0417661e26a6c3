//! Initial conditions of an episode: where the robot and debris start and what they look like.

use crate::config::{Colour, DebrisShape, EnvConfig, Layout, Variant};
use crate::EnvRng;

/// The robot's start pose in every layout (X-MAGICAL never moves it): (0, -0.6) facing the goal.
pub const ROBOT_START_XY: [f32; 2] = [0.0, -0.6];

/// X-MAGICAL TestLayout's candidate x positions.
const XMAGICAL_XS: [f32; 4] = [-0.8, -0.32, 0.16, 0.64];

/// One debris at reset.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DebrisInit {
    /// Centre (world units).
    pub xy: [f32; 2],
    /// Outline.
    pub shape: DebrisShape,
    /// Colour.
    pub colour: Colour,
    /// Whether it counts towards the score (always true except non-target same-shape debris).
    pub is_target: bool,
}

/// Everything drawn at reset.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeInit {
    /// Debris, in state-vector order.
    pub debris: Vec<DebrisInit>,
    /// Goal-zone colour.
    pub goal_colour: Colour,
}

/// Centres for the fixed layout: X-MAGICAL's demo row (-0.5, 0, 0.5 at y = 0 for three),
/// generalised to rows of at most six, spaced `min(0.5, 2 / count)` apart.
fn fixed_positions(n: usize) -> Vec<[f32; 2]> {
    let mut out = Vec::with_capacity(n);
    let rows = n.div_ceil(6);
    for r in 0..rows {
        let count = (n - 6 * r).min(6);
        let spacing = (2.0 / count as f32).min(0.5);
        let y = 0.36 * r as f32;
        for i in 0..count {
            out.push([(i as f32 - (count as f32 - 1.0) / 2.0) * spacing, y]);
        }
    }
    out
}

/// Centres for the random layout. Up to four debris: X-MAGICAL's rule exactly (one shared y from
/// U(-0.1, 0.5), distinct x from {-0.8, -0.32, 0.16, 0.64}). More: distinct cells of a 0.4-spaced
/// grid (five columns; rows at y0 and y0 + 0.32 with y0 drawn in U(0.05, 0.12), and a lower row at
/// y0 - 0.32 without its centre cell, which is too close to the robot) with x jittered by up to
/// 0.04, so no two debris touch, and none touches the robot, a wall or the goal zone.
fn random_positions(n: usize, rng: &mut EnvRng) -> Vec<[f32; 2]> {
    if n <= XMAGICAL_XS.len() {
        let y = rng.uniform(-0.1, 0.5);
        let mut xs = XMAGICAL_XS;
        rng.shuffle(&mut xs);
        return xs[..n].iter().map(|&x| [x, y]).collect();
    }
    let y0 = rng.uniform(0.05, 0.12);
    let cols = [-0.8f32, -0.4, 0.0, 0.4, 0.8];
    let mut cells: Vec<[f32; 2]> = Vec::with_capacity(14);
    for dy in [0.0f32, 0.32] {
        cells.extend(cols.iter().map(|&x| [x, y0 + dy]));
    }
    cells.extend(cols.iter().filter(|&&x| x != 0.0).map(|&x| [x, y0 - 0.32]));
    rng.shuffle(&mut cells);
    cells.truncate(n);
    for c in &mut cells {
        c[0] += rng.uniform(-0.04, 0.04);
    }
    cells
}

/// Shapes X-MAGICAL's TestShape draws from.
const TEST_SHAPES: [DebrisShape; 4] =
    [DebrisShape::Square, DebrisShape::Pentagon, DebrisShape::Star, DebrisShape::Circle];

/// Draws an episode's initial conditions. Deterministic in (`cfg`, the state of `rng`).
pub fn sample(cfg: &EnvConfig, rng: &mut EnvRng) -> EpisodeInit {
    let n = cfg.num_debris;
    let positions = match cfg.layout {
        Layout::Fixed => fixed_positions(n),
        Layout::Random => random_positions(n, rng),
    };
    let mut goal_colour = cfg.goal_colour;
    let mut looks: Vec<(DebrisShape, Colour, bool)> = vec![(cfg.debris_shape, cfg.debris_colour, true); n];
    match cfg.variant {
        Variant::Standard => {}
        Variant::Shape => {
            for l in &mut looks {
                l.0 = TEST_SHAPES[rng.below(TEST_SHAPES.len())];
            }
        }
        Variant::Colour => {
            goal_colour = Colour::ALL[rng.below(Colour::ALL.len())];
            for l in &mut looks {
                l.1 = Colour::ALL[rng.below(Colour::ALL.len())];
            }
        }
        Variant::DomainShift => {
            goal_colour = Colour::ALL[rng.below(Colour::ALL.len())];
            for l in &mut looks {
                l.0 = DebrisShape::ALL[rng.below(DebrisShape::ALL.len())];
            }
        }
        Variant::SameShape => {
            let mut others: Vec<DebrisShape> =
                DebrisShape::ALL.iter().copied().filter(|&s| s != cfg.target_shape).collect();
            rng.shuffle(&mut others);
            for (i, l) in looks.iter_mut().enumerate() {
                *l = if i < cfg.same_shape_k {
                    (cfg.target_shape, cfg.debris_colour, true)
                } else {
                    (others[i - cfg.same_shape_k], cfg.debris_colour, false)
                };
            }
            rng.shuffle(&mut looks);
        }
    }
    let debris = positions
        .into_iter()
        .zip(looks)
        .map(|(xy, (shape, colour, is_target))| DebrisInit { xy, shape, colour, is_target })
        .collect();
    EpisodeInit { debris, goal_colour }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::MAX_DEBRIS;

    #[test]
    fn fixed_layout_of_three_is_xmagicals_demo() {
        assert_eq!(fixed_positions(3), vec![[-0.5, 0.0], [0.0, 0.0], [0.5, 0.0]]);
    }

    #[test]
    fn layouts_never_overlap_and_stay_clear_of_robot_walls_goal() {
        let mut rng = EnvRng::seed(3);
        for n in 1..=MAX_DEBRIS {
            for layout in [Layout::Fixed, Layout::Random] {
                for _ in 0..50 {
                    let cfg = EnvConfig { num_debris: n, layout, ..EnvConfig::default() };
                    let init = sample(&cfg, &mut rng);
                    assert_eq!(init.debris.len(), n);
                    // 0.156 is the largest debris radius (the star); keep a small gap.
                    let r = crate::shape::STAR_OUTER_RADIUS;
                    for (i, a) in init.debris.iter().enumerate() {
                        assert!(a.xy[0].abs() + r < 1.1 && a.xy[1] + r < 0.76, "{n} {layout}: {a:?}");
                        let dr = ((a.xy[0] - ROBOT_START_XY[0]).powi(2) + (a.xy[1] - ROBOT_START_XY[1]).powi(2)).sqrt();
                        assert!(dr > r + 0.2, "{n} {layout}: debris {i} touches the robot");
                        assert!(a.xy[1] - r > ROBOT_START_XY[1] + 0.05, "{n} {layout}: debris below the stick");
                        for b in &init.debris[i + 1..] {
                            let d = ((a.xy[0] - b.xy[0]).powi(2) + (a.xy[1] - b.xy[1]).powi(2)).sqrt();
                            assert!(d > 2.0 * r, "{n} {layout}: overlap {a:?} {b:?}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn same_shape_has_exactly_k_targets_and_distinct_others() {
        let mut rng = EnvRng::seed(5);
        for k in 1..=2 {
            let cfg = EnvConfig { variant: Variant::SameShape, same_shape_k: k, ..EnvConfig::default() };
            for _ in 0..20 {
                let init = sample(&cfg, &mut rng);
                let targets: Vec<_> = init.debris.iter().filter(|d| d.is_target).collect();
                assert_eq!(targets.len(), k);
                assert!(targets.iter().all(|d| d.shape == cfg.target_shape));
                let others: Vec<_> = init.debris.iter().filter(|d| !d.is_target).map(|d| d.shape).collect();
                assert!(others.iter().all(|&s| s != cfg.target_shape));
                let mut dedup = others.clone();
                dedup.dedup();
                assert_eq!(dedup.len(), others.len());
            }
        }
    }
}
