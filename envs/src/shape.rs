//! Debris outlines in the body frame, shared by physics, rendering and boxes.

use crate::config::DebrisShape;
use std::f32::consts::PI;

/// X-MAGICAL's debris size parameter: every shape has the area of a circle of this radius.
pub const DEBRIS_SIZE: f32 = 0.12;
/// Star outer radius (X-MAGICAL).
pub const STAR_OUTER_RADIUS: f32 = 0.156;
/// Star inner radius (X-MAGICAL).
pub const STAR_INNER_RADIUS: f32 = 0.078;
/// Vertices used to draw a circle (X-MAGICAL draws 100-gons).
pub const CIRCLE_SEGMENTS: usize = 100;

/// Circumradius of a regular n-gon with the area of a circle of radius [`DEBRIS_SIZE`].
fn equal_area_circumradius(n: usize) -> f32 {
    let area = PI * DEBRIS_SIZE * DEBRIS_SIZE;
    (2.0 * area / (n as f32 * (2.0 * PI / n as f32).sin())).sqrt()
}

/// Regular polygon with `n` vertices and circumradius `r`, first vertex at angle `phase`.
fn regular(n: usize, r: f32, phase: f32) -> Vec<[f32; 2]> {
    (0..n)
        .map(|i| {
            let a = phase + 2.0 * PI * i as f32 / n as f32;
            [r * a.cos(), r * a.sin()]
        })
        .collect()
}

/// The outline of a shape, counter-clockwise, centred on the origin (the centre of mass for all
/// shapes here, which are centrally symmetric about it or regular).
pub fn outline(shape: DebrisShape) -> Vec<[f32; 2]> {
    let up = PI / 2.0;
    match shape {
        // Axis-aligned: vertices at 45 degrees.
        DebrisShape::Square => regular(4, equal_area_circumradius(4), PI / 4.0),
        DebrisShape::Circle => regular(CIRCLE_SEGMENTS, DEBRIS_SIZE, 0.0),
        DebrisShape::Triangle => regular(3, equal_area_circumradius(3), up),
        DebrisShape::Pentagon => regular(5, equal_area_circumradius(5), up),
        DebrisShape::Hexagon => regular(6, equal_area_circumradius(6), 0.0),
        DebrisShape::Star => (0..10)
            .map(|i| {
                let r = if i % 2 == 0 { STAR_OUTER_RADIUS } else { STAR_INNER_RADIUS };
                let a = up + PI * i as f32 / 5.0;
                [r * a.cos(), r * a.sin()]
            })
            .collect(),
    }
}

/// Convex pieces whose union is the shape, for collision: one piece except for the star
/// (a pentagon core plus five point triangles).
pub fn convex_pieces(shape: DebrisShape) -> Vec<Vec<[f32; 2]>> {
    match shape {
        DebrisShape::Star => {
            let v = outline(shape);
            let core: Vec<[f32; 2]> = (0..5).map(|i| v[2 * i + 1]).collect();
            let mut pieces = vec![core];
            for i in 0..5 {
                pieces.push(vec![v[(2 * i + 9) % 10], v[2 * i], v[2 * i + 1]]);
            }
            pieces
        }
        _ => vec![outline(shape)],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn area(poly: &[[f32; 2]]) -> f32 {
        let n = poly.len();
        (0..n)
            .map(|i| {
                let (a, b) = (poly[i], poly[(i + 1) % n]);
                a[0] * b[1] - b[0] * a[1]
            })
            .sum::<f32>()
            / 2.0
    }

    #[test]
    fn polygons_have_the_area_of_the_debris_circle() {
        let target = PI * DEBRIS_SIZE * DEBRIS_SIZE;
        for s in [DebrisShape::Square, DebrisShape::Triangle, DebrisShape::Pentagon, DebrisShape::Hexagon] {
            let a = area(&outline(s));
            assert!((a - target).abs() < 1e-5, "{s}: {a} vs {target}");
        }
        // A 100-gon is within 0.1% of the circle.
        assert!((area(&outline(DebrisShape::Circle)) / target - 1.0).abs() < 1e-3);
    }

    #[test]
    fn square_and_pentagon_match_xmagical_sides() {
        let sq = outline(DebrisShape::Square);
        let side = ((sq[0][0] - sq[1][0]).powi(2) + (sq[0][1] - sq[1][1]).powi(2)).sqrt();
        assert!((side - 0.2127).abs() < 1e-4, "square side {side}");
        let p = outline(DebrisShape::Pentagon);
        let side = ((p[0][0] - p[1][0]).powi(2) + (p[0][1] - p[1][1]).powi(2)).sqrt();
        assert!((side - 0.1622).abs() < 1e-4, "pentagon side {side}");
    }

    #[test]
    fn star_pieces_cover_the_star_area() {
        let total: f32 = convex_pieces(DebrisShape::Star).iter().map(|p| area(p)).sum();
        let star = area(&outline(DebrisShape::Star));
        assert!(total > 0.0 && (total - star).abs() < 1e-6, "{total} vs {star}");
    }
}
