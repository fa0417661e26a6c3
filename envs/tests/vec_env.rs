//! The vector environment: equal to stepping single environments, masked resets, autoreset,
//! and all-or-nothing validation of a batch; stepped on the calling thread (a one-thread pool)
//! and in parallel alike.

use virl_envs::{AutoReset, Embodiment, EnvConfig, EnvError, EnvRng, SweepToGoalEnv, VecEnv, VecStepBuffers};

struct Out {
    states: Vec<f32>,
    frames: Vec<u8>,
    rewards: Vec<f32>,
    scores: Vec<f32>,
    truncated: Vec<bool>,
    finals: Vec<f32>,
}

impl Out {
    fn new(n: usize, sd: usize, size: u32) -> Self {
        Self {
            states: vec![0.0; n * sd],
            frames: vec![0; n * (size * size * 3) as usize],
            rewards: vec![0.0; n],
            scores: vec![0.0; n],
            truncated: vec![false; n],
            finals: vec![f32::NAN; n * sd],
        }
    }
    fn bufs(&mut self, size: u32) -> VecStepBuffers<'_> {
        VecStepBuffers {
            states: &mut self.states,
            frames: Some((&mut self.frames, size)),
            rewards: &mut self.rewards,
            scores: &mut self.scores,
            truncated: &mut self.truncated,
            final_states: Some(&mut self.finals),
        }
    }
}

/// `f` on a rayon pool of `threads` threads: one thread steps the envs on the calling thread,
/// more step them in parallel (`virl_envs::VecEnv`'s docs).
fn on_threads(threads: usize, f: impl FnOnce() + Send) {
    rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("pool").install(f)
}

#[test]
fn vec_env_equals_independent_single_envs() {
    for threads in [1, 3] {
        on_threads(threads, vec_env_equals_independent_single_envs_here);
    }
}

fn vec_env_equals_independent_single_envs_here() {
    let cfg = EnvConfig::new(Embodiment::Gripper, 3);
    let (n, size) = (5usize, 48u32);
    let mut venv = VecEnv::new(cfg.clone(), n, 100).expect("vec env");
    let (ad, sd) = (venv.spec().action_dim, venv.spec().state_dim);
    let mut singles: Vec<SweepToGoalEnv> = (0..n)
        .map(|i| {
            let mut e = SweepToGoalEnv::new(cfg.clone()).expect("env");
            e.reset(Some(100 + i as u64));
            e
        })
        .collect();
    let mut out = Out::new(n, sd, size);
    let mut rng = EnvRng::seed(4);
    for _ in 0..30 {
        let actions: Vec<f32> = (0..n * ad).map(|_| rng.uniform(-1.0, 1.0)).collect();
        venv.step(&actions, AutoReset::Disabled, out.bufs(size)).expect("step");
        for (i, e) in singles.iter_mut().enumerate() {
            let o = e.step(&actions[i * ad..(i + 1) * ad]).expect("step");
            assert_eq!(e.state(), out.states[i * sd..(i + 1) * sd].to_vec());
            assert_eq!(o.reward.to_bits(), out.rewards[i].to_bits());
            assert_eq!(o.eval_score, out.scores[i]);
            let fl = (size * size * 3) as usize;
            assert!(e.render(size).expect("render") == out.frames[i * fl..(i + 1) * fl], "frame {i}");
        }
    }
}

#[test]
fn masked_reset_touches_only_masked_envs() {
    let cfg = EnvConfig::new(Embodiment::ShortStick, 2);
    let n = 4;
    let mut venv = VecEnv::new(cfg, n, 0).expect("vec env");
    let sd = venv.spec().state_dim;
    let mut out = Out::new(n, sd, 32);
    venv.step(&vec![0.8; n * 2], AutoReset::Disabled, out.bufs(32)).expect("step");
    let moved = out.states.clone();
    let mut states = vec![0.0; n * sd];
    venv.reset(Some(&[false, true, false, true]), None, &mut states, None).expect("reset");
    for i in 0..n {
        let row = &states[i * sd..(i + 1) * sd];
        if i % 2 == 0 {
            assert_eq!(row, &moved[i * sd..(i + 1) * sd], "env {i} should be untouched");
        } else {
            assert_eq!((row[0], row[1]), (0.0, -0.6), "env {i} back at the start");
            assert_eq!(venv.envs()[i].steps(), 0);
        }
    }
    assert!(matches!(venv.reset(Some(&[true]), None, &mut states, None), Err(EnvError::BufferSize { .. })));
}

#[test]
fn same_step_autoreset_reports_final_states_and_restarts() {
    for threads in [1, 3] {
        on_threads(threads, same_step_autoreset_here);
    }
}

fn same_step_autoreset_here() {
    let cfg = EnvConfig { max_episode_steps: Some(3), ..EnvConfig::new(Embodiment::MediumStick, 1) };
    let n = 2;
    let mut venv = VecEnv::new(cfg.clone(), n, 7).expect("vec env");
    let sd = venv.spec().state_dim;
    let mut out = Out::new(n, sd, 32);
    let mut single = SweepToGoalEnv::new(cfg).expect("env");
    single.reset(Some(7));
    for k in 1..=3 {
        venv.step(&[0.8, 0.0, 0.8, 0.0], AutoReset::SameStep, out.bufs(32)).expect("step");
        single.step(&[0.8, 0.0]).expect("step");
        assert_eq!(out.truncated, vec![k == 3; n]);
    }
    // The final state is the third step's; the returned state is a fresh episode's.
    assert_eq!(out.finals[..sd].to_vec(), single.state());
    assert_eq!((out.states[0], out.states[1]), (0.0, -0.6));
    assert_eq!(venv.envs()[0].steps(), 0);
    // Disabled mode refuses to step finished envs instead of silently resetting.
    for _ in 0..3 {
        venv.step(&[0.0; 4], AutoReset::Disabled, out.bufs(32)).expect("step");
    }
    assert!(matches!(venv.step(&[0.0; 4], AutoReset::Disabled, out.bufs(32)), Err(EnvError::EpisodeOver { .. })));
}

#[test]
fn a_bad_batch_changes_nothing() {
    let mut venv = VecEnv::new(EnvConfig::new(Embodiment::ShortStick, 2), 3, 0).expect("vec env");
    let sd = venv.spec().state_dim;
    let mut out = Out::new(3, sd, 32);
    let mut actions = vec![0.5f32; 6];
    actions[5] = f32::NAN;
    assert!(matches!(
        venv.step(&actions, AutoReset::Disabled, out.bufs(32)),
        Err(EnvError::NonFiniteAction { index: 5, .. })
    ));
    assert!(matches!(venv.step(&[0.5; 5], AutoReset::Disabled, out.bufs(32)), Err(EnvError::BufferSize { .. })));
    assert!(venv.envs().iter().all(|e| e.steps() == 0));
    let mut short = Out::new(2, sd, 32);
    let err = venv.step(&[0.5; 6], AutoReset::Disabled, short.bufs(32));
    assert!(matches!(err, Err(EnvError::BufferSize { what: "states", .. })), "{err:?}");
    assert!(venv.envs().iter().all(|e| e.steps() == 0));
}
