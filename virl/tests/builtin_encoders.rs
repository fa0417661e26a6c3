//! The built-in encoders: each never saw its embodiment, and its reward rises over an expert
//! episode of that embodiment that it never saw.

use virl::{builtin_encoders, EnvReward, RewardModel};
use virl_envs::{Embodiment, EnvConfig, Expert, ExpertConfig, SweepToGoalEnv};

#[test]
fn each_builtin_encoder_never_saw_its_embodiment() {
    assert_eq!(builtin_encoders::NAMES.len(), Embodiment::ALL.len());
    for name in builtin_encoders::NAMES {
        let model = RewardModel::open(&format!("builtin:{name}")).unwrap();
        let trained = model.trained_on.as_ref().unwrap_or_else(|| panic!("{name}: no trained_on record"));
        assert!(
            !trained.embodiments.iter().any(|e| virl::name_key(e) == *name),
            "{name}: trained on {:?}",
            trained.embodiments
        );
        assert_eq!(trained.embodiments.len(), 3, "{name}: the other three embodiments");
        assert_eq!(model.render_size_px(), 64);
    }
    assert!(RewardModel::open("builtin:short-stick").is_ok(), "names ignore case and dashes");
    let err = RewardModel::open("builtin:robot").unwrap_err().to_string();
    assert!(err.contains("unknown built-in encoder") && err.contains("gripper"), "{err}");
}

#[test]
fn the_reward_of_an_unseen_embodiment_rises_from_start_to_success() {
    for name in builtin_encoders::NAMES {
        let embodiment: Embodiment = name.parse().unwrap();
        let mut reward = EnvReward::new(RewardModel::open(&format!("builtin:{name}")).unwrap());
        let mut env = SweepToGoalEnv::new(EnvConfig::new(embodiment, 1)).unwrap();
        env.reset(Some(11));
        let first = reward.rewards(std::slice::from_mut(&mut env)).unwrap()[0];
        let mut expert = Expert::new(ExpertConfig { seed: 3, ..ExpertConfig::default() });
        let mut a = vec![0.0; env.spec().action_dim];
        while !env.is_success() && !env.is_over() {
            expert.act(&env, &mut a);
            env.step(&a).unwrap();
        }
        assert!(env.is_success(), "{name}: the expert must succeed on this layout");
        let last = reward.rewards(std::slice::from_mut(&mut env)).unwrap()[0];
        assert!(last > first + 0.3, "{name}: reward {first} at the start, {last} at success");
    }
}
