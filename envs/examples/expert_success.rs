//! Success rates of the scripted experts, printed as JSON lines (one per embodiment and debris
//! count).
//!
//! `cargo run --release -p virl-envs --example expert_success -- --episodes 100 --debris 1,2,3`

use virl_envs::{Embodiment, EnvConfig, Expert, ExpertConfig, SweepToGoalEnv, Variant};

mod common;
use common::arg;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let episodes: u64 = arg("--episodes", "100").parse()?;
    let variant: Variant = arg("--variant", "standard").parse()?;
    let steps: Option<u32> = arg("--max-steps", "").parse().ok();
    let embs: Vec<Embodiment> = arg("--embodiment", "gripper,shortstick,mediumstick,longstick")
        .split(',')
        .map(str::parse)
        .collect::<Result<_, _>>()?;
    for e in embs {
        for n in arg("--debris", "1,2,3").split(',') {
            let n: usize = n.parse()?;
            let cfg = EnvConfig { variant, max_episode_steps: steps, ..EnvConfig::new(e, n) };
            let mut env = SweepToGoalEnv::new(cfg)?;
            let mut expert = Expert::new(ExpertConfig { seed: 1, ..ExpertConfig::default() });
            let mut action = vec![0.0; env.spec().action_dim];
            let (mut wins, mut score_sum, mut steps_sum) = (0u64, 0.0f64, 0u64);
            for ep in 0..episodes {
                env.reset(Some(1000 + ep));
                expert.reset();
                let mut first_win = None;
                loop {
                    expert.act(&env, &mut action);
                    let o = env.step(&action)?;
                    if o.eval_score >= 1.0 && first_win.is_none() {
                        first_win = Some(env.steps());
                    }
                    if o.truncated {
                        break;
                    }
                }
                score_sum += env.eval_score() as f64;
                if env.is_success() {
                    wins += 1;
                    steps_sum += first_win.unwrap_or(env.steps()) as u64;
                }
            }
            println!(
                "{{\"embodiment\":\"{e}\",\"debris\":{n},\"variant\":\"{variant}\",\"episodes\":{episodes},\"success_rate\":{:.3},\"mean_score\":{:.3},\"mean_steps_to_success\":{:.1},\"max_episode_steps\":{}}}",
                wins as f64 / episodes as f64,
                score_sum / episodes as f64,
                if wins > 0 { steps_sum as f64 / wins as f64 } else { f64::NAN },
                env.spec().max_episode_steps
            );
        }
    }
    Ok(())
}
