//! Behaviour of single environments: determinism, bad input, pushing scores, physical sanity.

use proptest::prelude::*;
use virl_envs::{Embodiment, EnvConfig, EnvError, Layout, SweepToGoalEnv, Variant};

const ALL: [Embodiment; 4] =
    [Embodiment::Gripper, Embodiment::ShortStick, Embodiment::MediumStick, Embodiment::LongStick];

fn actions(dim: usize, steps: usize, seed: u64) -> Vec<Vec<f32>> {
    let mut rng = virl_envs::EnvRng::seed(seed);
    (0..steps).map(|_| (0..dim).map(|_| rng.uniform(-1.0, 1.0)).collect()).collect()
}

fn rollout(cfg: &EnvConfig, seed: u64, acts: &[Vec<f32>]) -> (Vec<Vec<u32>>, Vec<Vec<u8>>) {
    let mut env = SweepToGoalEnv::new(cfg.clone()).expect("env");
    env.reset(Some(seed));
    let mut states = vec![];
    let mut frames = vec![];
    for a in acts {
        env.step(a).expect("step");
        states.push(env.state().iter().map(|x| x.to_bits()).collect());
        frames.push(env.render(64).expect("render"));
    }
    (states, frames)
}

#[test]
fn same_seed_and_actions_are_bit_identical_and_seeds_differ() {
    for e in ALL {
        let cfg = EnvConfig { variant: Variant::DomainShift, ..EnvConfig::new(e, 4) };
        let acts = actions(cfg_dim(e), 45, 9);
        let a = rollout(&cfg, 11, &acts);
        let b = rollout(&cfg, 11, &acts);
        assert!(a == b, "{e}: two runs differ");
        let c = rollout(&cfg, 12, &acts);
        assert_ne!(a.0, c.0, "{e}: different seeds gave the same states");
    }
}

fn cfg_dim(e: Embodiment) -> usize {
    if e == Embodiment::Gripper {
        3
    } else {
        2
    }
}

#[test]
fn bad_actions_are_typed_errors_and_change_nothing() {
    let mut env = SweepToGoalEnv::new(EnvConfig::new(Embodiment::ShortStick, 3)).expect("env");
    env.step(&[0.5, 0.1]).expect("step");
    let before = env.state();
    assert!(matches!(env.step(&[0.5]), Err(EnvError::ActionLength { expected: 2, got: 1, .. })));
    assert!(matches!(env.step(&[0.5, 0.1, 0.0]), Err(EnvError::ActionLength { expected: 2, got: 3, .. })));
    assert!(matches!(env.step(&[f32::NAN, 0.0]), Err(EnvError::NonFiniteAction { index: 0, .. })));
    assert!(matches!(env.step(&[0.0, f32::INFINITY]), Err(EnvError::NonFiniteAction { index: 1, .. })));
    assert_eq!(env.state(), before);
    assert_eq!(env.steps(), 1);
    let msg = env.step(&[0.5]).unwrap_err().to_string();
    assert!(msg.contains("shortstick") && msg.contains('2'), "{msg}");
    assert!(matches!(env.render(8), Err(EnvError::FrameSize(8))));
    let mut small = vec![0u8; 10];
    assert!(matches!(env.render_into(64, &mut small), Err(EnvError::BufferSize { .. })));
}

#[test]
fn invalid_configs_are_rejected() {
    for cfg in [
        EnvConfig::new(Embodiment::Gripper, 0),
        EnvConfig::new(Embodiment::Gripper, 13),
        EnvConfig { variant: Variant::SameShape, same_shape_k: 3, ..EnvConfig::new(Embodiment::Gripper, 3) },
        EnvConfig { max_episode_steps: Some(0), ..EnvConfig::default() },
    ] {
        assert!(matches!(SweepToGoalEnv::new(cfg), Err(EnvError::InvalidConfig(_))));
    }
    assert!(matches!("tentacle".parse::<Embodiment>(), Err(EnvError::UnknownName { .. })));
    assert_eq!("short-stick".parse::<Embodiment>().ok(), Some(Embodiment::ShortStick));
    assert_eq!("domain_shift".parse::<Variant>().ok(), Some(Variant::DomainShift));
}

#[test]
fn episodes_truncate_at_the_spec_length_and_then_refuse_steps() {
    for (e, len) in [(Embodiment::Gripper, 100), (Embodiment::LongStick, 50)] {
        let mut env = SweepToGoalEnv::new(EnvConfig::new(e, 2)).expect("env");
        assert_eq!(env.spec().max_episode_steps, len);
        let a = vec![0.0; env.spec().action_dim];
        for k in 1..=len {
            let o = env.step(&a).expect("step");
            assert_eq!(o.truncated, k == len, "{e} step {k}");
        }
        assert!(matches!(env.step(&a), Err(EnvError::EpisodeOver { .. })));
        env.reset(None);
        assert!(env.step(&a).is_ok());
    }
    let env = SweepToGoalEnv::new(EnvConfig { max_episode_steps: Some(7), ..EnvConfig::default() }).expect("env");
    assert_eq!(env.spec().max_episode_steps, 7);
}

#[test]
fn pushing_a_debris_into_the_goal_raises_score_and_reward() {
    // Driving straight up from the fixed layout pushes the middle debris into the goal.
    for e in [Embodiment::Gripper, Embodiment::ShortStick, Embodiment::MediumStick] {
        let cfg = EnvConfig { layout: Layout::Fixed, ..EnvConfig::new(e, 3) };
        let mut env = SweepToGoalEnv::new(cfg).expect("env");
        let r0 = env.reward();
        assert_eq!(env.eval_score(), 0.0);
        let a = if e == Embodiment::Gripper { vec![1.0, 0.0, 0.0] } else { vec![1.0, 0.0] };
        let mut last = None;
        for _ in 0..20 {
            last = Some(env.step(&a).expect("step"));
        }
        let o = last.expect("stepped");
        assert!((o.eval_score - 1.0 / 3.0).abs() < 1e-6, "{e}: score {}", o.eval_score);
        assert!(o.reward > r0 + 0.3, "{e}: reward {r0} -> {}", o.reward);
        assert!(env.debris_in_goal(1) && !env.debris_in_goal(0) && !env.debris_in_goal(2));
    }
}

#[test]
fn state_layout_matches_the_documented_table() {
    let cfg = EnvConfig { variant: Variant::SameShape, ..EnvConfig::new(Embodiment::Gripper, 3) };
    let env = SweepToGoalEnv::new(cfg).expect("env");
    let s = env.state();
    let n = 3;
    assert_eq!(s.len(), 4 + 4 * n + 1 + n);
    let r = env.robot_pose();
    assert_eq!((s[0], s[1]), (r.xy[0], r.xy[1]));
    for i in 0..n {
        let d = env.debris_pose(i);
        assert_eq!((s[2 + 2 * i], s[3 + 2 * i]), (d.xy[0], d.xy[1]));
        let dist = ((r.xy[0] - d.xy[0]).powi(2) + (r.xy[1] - d.xy[1]).powi(2)).sqrt() / 2.828;
        assert!((s[4 + 2 * n + i] - dist).abs() < 1e-6);
        assert!((s[4 + 3 * n + i] - (1.0 - d.xy[1]).abs() / 2.828).abs() < 1e-6);
        let target = env.episode().debris[i].is_target;
        assert_eq!(s[4 + 4 * n + 1 + i], if target { 1.0 } else { 0.0 });
    }
    assert_eq!((s[2 + 2 * n], s[3 + 2 * n]), (1.0, 0.0));
    assert_eq!(s[4 + 4 * n], 1.0, "fingers start open");
    assert_eq!(s[4 + 4 * n + 1..].iter().filter(|&&x| x == 1.0).count(), 2, "k = 2 targets");
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    /// Random configs and random actions keep every body finite and inside the arena.
    #[test]
    fn random_steps_keep_bodies_finite_and_inside(
        emb in 0usize..4, n in 1usize..=12, variant in 0usize..4, seed in any::<u64>(),
    ) {
        let e = ALL[emb];
        let variant = [Variant::Standard, Variant::Shape, Variant::Colour, Variant::DomainShift][variant];
        let mut env = SweepToGoalEnv::new(EnvConfig { variant, ..EnvConfig::new(e, n) }).expect("env");
        env.reset(Some(seed));
        let acts = actions(env.spec().action_dim, env.spec().max_episode_steps as usize, seed);
        // Half-width of the arena plus a small penetration allowance.
        let lim = 1.1 + 0.02;
        for a in &acts {
            env.step(a).expect("step");
            prop_assert!(env.is_finite());
            let r = env.robot_pose();
            prop_assert!(r.xy[0].abs() < lim && r.xy[1].abs() < lim, "robot left the arena: {:?}", r);
            for i in 0..n {
                let d = env.debris_pose(i);
                prop_assert!(d.xy[0].abs() < lim && d.xy[1].abs() < lim, "debris {} left the arena: {:?}", i, d);
            }
            prop_assert!((0.0..=1.0).contains(&env.eval_score()));
        }
    }
}
