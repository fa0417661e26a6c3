//! Criterion benchmarks of one environment step: state only, and with a 112 px frame rendered.
//! `cargo bench -p virl-envs`; the JSON-printing equivalent is the `throughput` example.

use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;
use virl_envs::{Embodiment, EnvConfig, EnvRng, SweepToGoalEnv};

fn bench_step(c: &mut Criterion) {
    for e in [Embodiment::Gripper, Embodiment::ShortStick, Embodiment::MediumStick, Embodiment::LongStick] {
        for render in [None, Some(112u32)] {
            let name = format!("step/{e}/{}", render.map_or("state".to_string(), |s| format!("render{s}")));
            let mut env = SweepToGoalEnv::new(EnvConfig::new(e, 3)).expect("env");
            let mut rng = EnvRng::seed(0);
            let mut action = vec![0.0f32; env.spec().action_dim];
            let mut state = vec![0.0f32; env.spec().state_dim];
            let mut frame = vec![0u8; 112 * 112 * 3];
            c.bench_function(&name, |b| {
                b.iter(|| {
                    action.iter_mut().for_each(|a| *a = rng.uniform(-1.0, 1.0));
                    let out = env.step(&action).expect("step");
                    env.state_into(&mut state).expect("state");
                    if let Some(s) = render {
                        env.render_into(s, &mut frame).expect("render");
                    }
                    if out.truncated {
                        env.reset(None);
                    }
                    black_box((&state, &frame));
                })
            });
        }
    }
}

criterion_group!(benches, bench_step);
criterion_main!(benches);
