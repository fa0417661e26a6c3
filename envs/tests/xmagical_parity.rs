//! Parity with X-MAGICAL 0.0.4's own trajectories (`tests/data/xmagical-trajectories.json`,
//! recorded from the original under constant actions from the Demo layout).
//!
//! The physics engines differ (pymunk vs rapier), so contacts do not match to the digit. What must
//! match, with the tolerances stated in each test: the kinematics (speed profile, turn rates,
//! finger closing) and the outcomes (which debris reach the goal, and about when).

use serde_json::Value;
use virl_envs::{Embodiment, EnvConfig, Layout, SweepToGoalEnv};

const ALL: [Embodiment; 4] =
    [Embodiment::Gripper, Embodiment::ShortStick, Embodiment::MediumStick, Embodiment::LongStick];

fn reference() -> Value {
    serde_json::from_str(include_str!("data/xmagical-trajectories.json")).expect("reference JSON parses")
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array().expect("array").iter().map(|x| x.as_f64().unwrap_or(f64::NAN)).collect()
}

/// One reference sequence, and ours under the same action.
struct Pair {
    reference: Value,
    ours: Run,
}

#[derive(Default)]
struct Run {
    angle: Vec<f64>,
    speed: Vec<f64>,
    finger: Vec<f64>,
    states: Vec<Vec<f64>>,
    in_goal: Vec<usize>,
}

fn run(emb: Embodiment, action: &[f32], steps: usize) -> Run {
    let cfg = EnvConfig { layout: Layout::Fixed, ..EnvConfig::new(emb, 3) };
    let mut env = SweepToGoalEnv::new(cfg).expect("env");
    env.reset(Some(0));
    let state = |env: &SweepToGoalEnv| env.state().iter().map(|&x| x as f64).collect::<Vec<_>>();
    let mut r = Run { states: vec![state(&env)], ..Run::default() };
    for _ in 0..steps {
        env.step(action).expect("step");
        r.angle.push(env.robot_pose().angle_rad as f64);
        r.speed.push(env.robot_speed() as f64);
        r.finger.push(env.finger_width() as f64);
        r.states.push(state(&env));
        r.in_goal.push((0..3).filter(|&i| env.debris_in_goal(i)).count());
    }
    r
}

fn pair(e: Embodiment, seq: &str) -> Pair {
    let reference = reference()["embodiments"][e.name()][seq].clone();
    let action: Vec<f32> = floats(&reference["action"]).iter().map(|&x| x as f32).collect();
    let steps = reference["steps"].as_u64().expect("steps") as usize;
    Pair { ours: run(e, &action, steps), reference }
}

fn assert_close(what: &str, ours: &[f64], theirs: &[f64], tol: f64) {
    assert_eq!(ours.len(), theirs.len(), "{what}: lengths");
    for (i, (a, b)) in ours.iter().zip(theirs).enumerate() {
        assert!((a - b).abs() <= tol, "{what}, step {}: ours {a:.4}, X-MAGICAL {b:.4} (tolerance {tol})", i + 1);
    }
}

#[test]
fn initial_state_vector_matches_to_1e4() {
    for e in ALL {
        let p = pair(e, "forward");
        assert_close(&format!("{e} initial state"), &p.ours.states[0], &floats(&p.reference["state"][0]), 1e-4);
    }
}

/// Angle difference wrapped to (-pi, pi]: X-MAGICAL reports unwrapped angles.
fn wrapped(ours: &[f64], theirs: &[f64]) -> Vec<f64> {
    ours.iter()
        .zip(theirs)
        .map(|(a, b)| b + (a - b + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI)
        .collect()
}

#[test]
fn drive_speed_and_position_profiles_match() {
    // Free driving (the first 5 steps, before any debris is touched): speed within 0.01, robot y
    // within 0.005 world units. Pushing (up to step 12): robot y within 0.02. Rapier resolves
    // contacts before integrating positions while chipmunk integrates first, so a robot pushing
    // debris runs up to about 3% slower here while in contact.
    for e in ALL {
        for seq in ["forward", "forward_half"] {
            let p = pair(e, seq);
            let speed_ref = floats(&p.reference["speed"]);
            assert_close(&format!("{e} {seq} speed"), &p.ours.speed[..5], &speed_ref[..5], 0.01);
            let y_ours: Vec<f64> = p.ours.states[1..=12].iter().map(|s| s[1]).collect();
            let y_ref: Vec<f64> = (1..=12).map(|k| p.reference["state"][k][1].as_f64().unwrap_or(f64::NAN)).collect();
            assert_close(&format!("{e} {seq} robot y, free"), &y_ours[..5], &y_ref[..5], 0.005);
            assert_close(&format!("{e} {seq} robot y, pushing"), &y_ours, &y_ref, 0.02);
        }
    }
}

#[test]
fn turn_rates_match() {
    // Turning in place: the angle after every step within 0.02 rad (full rate, 0.3125 rad/step)
    // and 0.01 rad (small rate). The long stick jams on the bottom wall in both; there the jam
    // angle must agree within 0.06 rad.
    for e in ALL {
        for (seq, tol) in [("turn_left", 0.02), ("turn_small", 0.01)] {
            let p = pair(e, seq);
            let theirs = floats(&p.reference["angle"]);
            if e == Embodiment::LongStick {
                assert_close(
                    &format!("{e} {seq} spin-up"),
                    &wrapped(&p.ours.angle[..2], &theirs[..2]),
                    &theirs[..2],
                    tol,
                );
                let (a, b) = (p.ours.angle.last().copied().unwrap_or(0.0), theirs.last().copied().unwrap_or(0.0));
                assert!((a - b).abs() < 0.06, "{e} {seq}: jams at {a:.3} rad, X-MAGICAL at {b:.3}");
            } else {
                assert_close(&format!("{e} {seq} angle"), &wrapped(&p.ours.angle, &theirs), &theirs, tol);
            }
        }
    }
}

#[test]
fn gripper_closes_like_xmagical() {
    // Finger width after each step of a2 = 1 from open: within 0.03.
    let p = pair(Embodiment::Gripper, "close_gripper");
    assert_close("finger width", &p.ours.finger, &floats(&p.reference["finger_width"]), 0.03);
}

/// First step (1-based) at which the reference's middle debris is inside the goal: its centre
/// above 0.76 + the square's half side.
fn reference_goal_steps(states: &Value, half: f64) -> Vec<usize> {
    let states = states.as_array().expect("states");
    (0..3)
        .filter_map(|i| {
            states.iter().skip(1).position(|s| s[3 + 2 * i].as_f64().unwrap_or(0.0) >= 0.76 + half).map(|k| k + 1)
        })
        .collect()
}

#[test]
fn full_speed_push_scores_the_same_debris_at_about_the_same_step() {
    // Gripper, short and medium stick push the middle debris in (score 1/3); the long stick sweeps
    // all three (score 1). The step at which the count first reaches its final value must agree
    // within 2 steps (0.25 s), and the final count exactly.
    let half = 0.2127 / 2.0;
    for e in ALL {
        let p = pair(e, "forward");
        let ref_steps = reference_goal_steps(&p.reference["state"], half);
        let ref_final = ref_steps.len();
        let ref_when = ref_steps.iter().copied().max().expect("reference scores");
        let ours_final = *p.ours.in_goal.last().expect("steps");
        assert_eq!(ours_final, ref_final, "{e}: {ours_final} debris in the goal at the end, X-MAGICAL {ref_final}");
        let ours_when = p.ours.in_goal.iter().position(|&c| c == ref_final).expect("reaches") + 1;
        assert!(ours_when.abs_diff(ref_when) <= 2, "{e}: in the goal at step {ours_when}, X-MAGICAL {ref_when}");
        let final_score = floats(&p.reference["score"]).last().copied().unwrap_or(0.0);
        assert!((ours_final as f64 / 3.0 - final_score).abs() < 1e-3, "{e}: final score");
    }
}
