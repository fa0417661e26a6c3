//! Writes the initial frame of an environment to a PNG.
//!
//! `cargo run -p virl-envs --example snapshot -- --embodiment gripper --debris 3 --size 384 --out frame.png`

use std::io::BufWriter;
use virl_envs::{EnvConfig, Layout, SweepToGoalEnv, Variant};

mod common;
use common::arg;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let cfg = EnvConfig {
        embodiment: arg("--embodiment", "gripper").parse()?,
        num_debris: arg("--debris", "3").parse()?,
        variant: arg("--variant", "standard").parse::<Variant>()?,
        layout: arg("--layout", "fixed").parse::<Layout>()?,
        ..EnvConfig::default()
    };
    let size: u32 = arg("--size", "384").parse()?;
    let steps: u32 = arg("--steps", "0").parse()?;
    let mut env = SweepToGoalEnv::new(cfg)?;
    env.reset(Some(arg("--seed", "0").parse()?));
    let a = [0.6f32, 0.05, 1.0];
    for _ in 0..steps {
        env.step(&a[..env.spec().action_dim])?;
    }
    let frame = env.render(size)?;
    let out = arg("--out", "frame.png");
    let mut enc = png::Encoder::new(BufWriter::new(std::fs::File::create(&out)?), size, size);
    enc.set_color(png::ColorType::Rgb);
    enc.write_header()?.write_image_data(&frame)?;
    println!("wrote {out}");
    Ok(())
}
