//! X-MAGICAL's palette, as 8-bit sRGB.

use crate::config::Colour;

/// 8-bit RGB.
pub type Rgb = [u8; 3];

/// Outside the arena.
pub const BACKGROUND: Rgb = [231, 231, 234];
/// Arena floor.
pub const FLOOR: Rgb = [255, 255, 255];
/// Arena outline.
pub const FLOOR_OUTLINE: Rgb = [200, 200, 204];
/// Robot body fill.
pub const ROBOT: Rgb = [162, 163, 175];
/// Robot body outline.
pub const ROBOT_OUTLINE: Rgb = [144, 145, 159];
/// Eye whites.
pub const EYE: Rgb = [255, 255, 255];
/// Pupils.
pub const PUPIL: Rgb = [26, 26, 26];

/// Debris (fill, outline) for a palette colour.
pub fn debris(c: Colour) -> (Rgb, Rgb) {
    match c {
        Colour::Red => ([245, 129, 165], [243, 94, 141]),
        Colour::Green => ([195, 208, 130], [183, 198, 105]),
        Colour::Blue => ([135, 185, 211], [110, 170, 202]),
        Colour::Yellow => ([254, 213, 123], [254, 201, 86]),
    }
}

/// Goal zone (fill, outline): the outline is the debris fill, the fill that colour lightened
/// towards white by 0.485, which reproduces X-MAGICAL's red goal (250, 190, 209) exactly.
pub fn goal(c: Colour) -> (Rgb, Rgb) {
    let (fill, _) = debris(c);
    let light = fill.map(|v| (v as f32 + (255.0 - v as f32) * 0.485).round() as u8);
    (light, fill)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn red_goal_matches_xmagical() {
        assert_eq!(goal(Colour::Red), ([250, 190, 209], [245, 129, 165]));
    }
}
