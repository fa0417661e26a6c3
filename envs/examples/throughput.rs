//! Environment throughput, printed as one JSON line.
//!
//! ```text
//! cargo run --release -p virl-envs --example throughput -- \
//!     --embodiment gripper --debris 3 --render 112 --steps 20000 --envs 1
//! ```
//! `--render none|112|384` selects whether (and at what size) a frame is rendered every step;
//! `--envs N` steps a [`VecEnv`] of N environments with rayon (threads: `RAYON_NUM_THREADS`,
//! default all cores); `--steps` counts environment steps in total. Actions are uniform random
//! from a fixed seed; episodes are reset when they truncate (resets are included in the time).

use std::time::Instant;
use virl_envs::{AutoReset, EnvConfig, EnvRng, SweepToGoalEnv, VecEnv, VecStepBuffers};

mod common;
use common::arg;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let cfg = EnvConfig {
        embodiment: arg("--embodiment", "gripper").parse()?,
        num_debris: arg("--debris", "3").parse()?,
        ..EnvConfig::default()
    };
    let render = arg("--render", "112");
    let size: Option<u32> = if render == "none" { None } else { Some(render.parse()?) };
    let steps: usize = arg("--steps", "20000").parse()?;
    let n: usize = arg("--envs", "1").parse()?;
    let mut rng = EnvRng::seed(1);

    let start;
    let done;
    if n == 1 {
        let mut env = SweepToGoalEnv::new(cfg.clone())?;
        let ad = env.spec().action_dim;
        let mut state = vec![0.0f32; env.spec().state_dim];
        let mut frame = vec![0u8; size.map_or(0, |s| (s * s * 3) as usize)];
        let mut action = vec![0.0f32; ad];
        start = Instant::now();
        for _ in 0..steps {
            action.iter_mut().for_each(|a| *a = rng.uniform(-1.0, 1.0));
            let out = env.step(&action)?;
            env.state_into(&mut state)?;
            if let Some(s) = size {
                env.render_into(s, &mut frame)?;
            }
            if out.truncated {
                env.reset(None);
            }
        }
        done = steps;
    } else {
        let mut venv = VecEnv::new(cfg.clone(), n, 0)?;
        let (ad, sd) = (venv.spec().action_dim, venv.spec().state_dim);
        let mut states = vec![0.0f32; n * sd];
        let mut finals = vec![0.0f32; n * sd];
        let mut frames = vec![0u8; size.map_or(0, |s| n * (s * s * 3) as usize)];
        let (mut rewards, mut scores, mut truncated) = (vec![0.0f32; n], vec![0.0f32; n], vec![false; n]);
        let mut actions = vec![0.0f32; n * ad];
        let batches = steps.div_ceil(n);
        start = Instant::now();
        for _ in 0..batches {
            actions.iter_mut().for_each(|a| *a = rng.uniform(-1.0, 1.0));
            venv.step(
                &actions,
                AutoReset::SameStep,
                VecStepBuffers {
                    states: &mut states,
                    frames: size.map(|s| (frames.as_mut_slice(), s)),
                    rewards: &mut rewards,
                    scores: &mut scores,
                    truncated: &mut truncated,
                    final_states: Some(&mut finals),
                },
            )?;
        }
        done = batches * n;
    }
    let secs = start.elapsed().as_secs_f64();
    println!(
        "{{\"embodiment\":\"{}\",\"debris\":{},\"render\":\"{}\",\"envs\":{},\"threads\":{},\"steps\":{},\"seconds\":{:.4},\"steps_per_s\":{:.1},\"us_per_step\":{:.2}}}",
        cfg.embodiment,
        cfg.num_debris,
        render,
        n,
        if n == 1 { 1 } else { rayon::current_num_threads() },
        done,
        secs,
        done as f64 / secs,
        secs * 1e6 / done as f64
    );
    Ok(())
}
