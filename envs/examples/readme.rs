//! The README's "Rust in ten lines", kept compiling: `cargo run -p virl-envs --example readme`.

use virl_envs::{Embodiment, EnvConfig, Expert, ExpertConfig, SweepToGoalEnv};

fn main() -> Result<(), virl_envs::EnvError> {
    let mut env = SweepToGoalEnv::new(EnvConfig::new(Embodiment::MediumStick, 2))?;
    let mut expert = Expert::new(ExpertConfig { seed: 3, ..ExpertConfig::default() });
    let (mut action, mut frame) = (vec![0.0; env.spec().action_dim], vec![0u8; 112 * 112 * 3]);
    env.reset(Some(0));
    while !env.is_over() {
        expert.act(&env, &mut action);
        let out = env.step(&action)?; // reward, eval_score, truncated
        env.render_into(112, &mut frame)?; // RGB straight into your buffer
        let boxes = env.object_boxes(112); // agent, debris..., goal: id, class, bbox_xyxy_px
        if out.truncated {
            println!("{} objects in the last frame", boxes.len());
        }
    }
    println!("score {}", env.eval_score());
    Ok(())
}
