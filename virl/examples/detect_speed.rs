//! Frames per second of [`PixelDetector`] and [`TrackingDetector`] on the simulator's renders.
//!
//! `cargo run --release -p virl --example detect_speed -- [frames]` (default 2000 frames per size)
//! prints one JSON line per frame size (64 and 112 px). The frames come from expert episodes of
//! every embodiment with 1 to 6 debris in the colour variant, rendered once before timing.

use std::time::Instant;

use virl::{PixelDetector, TrackingDetector};
use virl_envs::{Embodiment, EnvConfig, Expert, ExpertConfig, SweepToGoalEnv, Variant};

fn frames(size: u32, count: usize) -> Result<Vec<Vec<u8>>, virl_envs::EnvError> {
    let mut out = Vec::with_capacity(count);
    let mut seed = 0u64;
    'outer: loop {
        for &embodiment in Embodiment::ALL {
            for n in 1..=6 {
                let cfg = EnvConfig { variant: Variant::Colour, ..EnvConfig::new(embodiment, n) };
                let mut env = SweepToGoalEnv::new(cfg)?;
                env.reset(Some(seed));
                let mut expert = Expert::new(ExpertConfig { seed, ..ExpertConfig::default() });
                let mut action = vec![0.0f32; env.spec().action_dim];
                seed += 1;
                while !env.is_over() {
                    out.push(env.render(size)?);
                    if out.len() == count {
                        break 'outer;
                    }
                    expert.act(&env, &mut action);
                    env.step(&action)?;
                }
            }
        }
    }
    Ok(out)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let count: usize = std::env::args().nth(1).map_or(Ok(2000), |s| s.parse())?;
    let det = PixelDetector::default();
    for size in [64u32, 112] {
        let frames = frames(size, count.max(1))?;
        let s = size as usize;
        let mut objects = 0usize;
        let t = Instant::now();
        for f in &frames {
            objects += det.detect(f, s, s)?.len();
        }
        let detect_s = t.elapsed().as_secs_f64();
        let mut tracker = TrackingDetector::new(det.clone());
        let t = Instant::now();
        for f in &frames {
            tracker.detect(f, s, s)?;
        }
        let track_s = t.elapsed().as_secs_f64();
        println!(
            "{{\"size\": {size}, \"frames\": {}, \"objects_per_frame\": {:.2}, \"detect_fps\": {:.0}, \"tracking_fps\": {:.0}, \
             \"us_per_frame\": {:.1}}}",
            frames.len(),
            objects as f64 / frames.len() as f64,
            frames.len() as f64 / detect_s,
            frames.len() as f64 / track_s,
            1e6 * detect_s / frames.len() as f64
        );
    }
    Ok(())
}
