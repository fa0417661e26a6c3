//! Renders an episode of each embodiment to an animated GIF and a PNG contact sheet.
//!
//! ```text
//! cargo run --release -p virl-envs --example episode_gif -- --out gifs --debris 3 --policy expert
//! ```
//! Writes `{out}/{embodiment}.gif` (8 fps, as simulated) and `{out}/{embodiment}_sheet.png`
//! (every 5th frame). `--policy expert|random|forward`, `--variant`, `--size`, `--seed`.

use image::codecs::gif::{GifEncoder, Repeat};
use image::{Delay, Frame, Rgba, RgbaImage};
use std::path::PathBuf;
use virl_envs::{Embodiment, EnvConfig, EnvRng, Expert, ExpertConfig, SweepToGoalEnv, Variant};

mod common;
use common::arg;

fn to_rgba(rgb: &[u8], size: u32) -> RgbaImage {
    RgbaImage::from_fn(size, size, |x, y| {
        let i = ((y * size + x) * 3) as usize;
        Rgba([rgb[i], rgb[i + 1], rgb[i + 2], 255])
    })
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out = PathBuf::from(arg("--out", "gifs"));
    std::fs::create_dir_all(&out)?;
    let size: u32 = arg("--size", "192").parse()?;
    let n: usize = arg("--debris", "3").parse()?;
    let seed: u64 = arg("--seed", "0").parse()?;
    let variant: Variant = arg("--variant", "standard").parse()?;
    let policy = arg("--policy", "expert");
    let embs: Vec<Embodiment> = arg("--embodiment", "gripper,shortstick,mediumstick,longstick")
        .split(',')
        .map(str::parse)
        .collect::<Result<_, _>>()?;
    for e in embs {
        let mut env = SweepToGoalEnv::new(EnvConfig { variant, ..EnvConfig::new(e, n) })?;
        env.reset(Some(seed));
        let mut expert = Expert::new(ExpertConfig { seed, ..ExpertConfig::default() });
        let mut rng = EnvRng::seed(seed);
        let mut action = vec![0.0f32; env.spec().action_dim];
        let mut frames = vec![env.render(size)?];
        loop {
            match policy.as_str() {
                "expert" => expert.act(&env, &mut action),
                "random" => action.iter_mut().for_each(|a| *a = rng.uniform(-1.0, 1.0)),
                _ => action.iter_mut().enumerate().for_each(|(i, a)| *a = if i == 0 { 1.0 } else { 0.0 }),
            }
            let o = env.step(&action)?;
            frames.push(env.render(size)?);
            if o.truncated {
                break;
            }
        }
        let gif_path = out.join(format!("{e}.gif"));
        let mut enc = GifEncoder::new_with_speed(std::fs::File::create(&gif_path)?, 10);
        enc.set_repeat(Repeat::Infinite)?;
        for f in &frames {
            enc.encode_frame(Frame::from_parts(to_rgba(f, size), 0, 0, Delay::from_numer_denom_ms(125, 1)))?;
        }
        drop(enc);
        let picked: Vec<&Vec<u8>> = frames.iter().step_by(5).collect();
        let cols = 7u32;
        let rows = (picked.len() as u32).div_ceil(cols);
        let mut sheet = RgbaImage::from_pixel(cols * size, rows * size, Rgba([40, 40, 40, 255]));
        for (k, f) in picked.iter().enumerate() {
            let (cx, cy) = ((k as u32 % cols) * size, (k as u32 / cols) * size);
            image::imageops::overlay(&mut sheet, &to_rgba(f, size), cx as i64, cy as i64);
        }
        let sheet_path = out.join(format!("{e}_sheet.png"));
        sheet.save(&sheet_path)?;
        println!(
            "{{\"embodiment\":\"{e}\",\"frames\":{},\"eval_score\":{:.3},\"gif\":\"{}\",\"sheet\":\"{}\"}}",
            frames.len(),
            env.eval_score(),
            gif_path.display(),
            sheet_path.display()
        );
    }
    Ok(())
}
