//! A pure-Rust rollout with the learned VIRL reward: the scripted expert sweeps 3 debris with the
//! gripper while the built-in encoder that never saw the gripper scores every frame.
//!
//! `cargo run --release -p virl --example rollout -- [embodiment] [debris] [encoder]`
//! (defaults: gripper 3 builtin:gripper; the encoder may be a `virl pretrain` folder)

use virl::{EnvReward, RewardModel};
use virl_envs::{Embodiment, EnvConfig, Expert, ExpertConfig, SweepToGoalEnv};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let embodiment: Embodiment = args.get(1).map_or("gripper", String::as_str).parse()?;
    let debris: usize = args.get(2).map_or(Ok(3), |s| s.parse())?;
    let encoder = args.get(3).cloned().unwrap_or_else(|| format!("builtin:{}", embodiment.name()));

    let mut reward = EnvReward::new(RewardModel::open(&encoder)?);
    let mut env = SweepToGoalEnv::new(EnvConfig::new(embodiment, debris))?;
    env.reset(Some(0));
    let mut expert = Expert::new(ExpertConfig::default());
    let mut action = vec![0.0; env.spec().action_dim];
    println!("{encoder} scoring the {embodiment} expert with {debris} debris");
    println!("step  learned reward  env reward  eval_score");
    while !env.is_over() {
        expert.act(&env, &mut action);
        let out = env.step(&action)?;
        // the learned reward of the frame after the step, boxes from the simulator
        let r = reward.rewards(std::slice::from_mut(&mut env))?[0];
        if env.steps() % 5 == 0 || env.is_over() {
            println!("{:4}  {r:14.3}  {:10.3}  {:10.2}", env.steps(), out.reward, out.eval_score);
        }
    }
    Ok(())
}
