//! The pretraining loop on real simulator videos: an interrupted run resumes bit for bit, a
//! folder never mixes two runs, the log follows the state, the encoder folder loads back, and the
//! command-line tool trains, resumes and evaluates.

use std::path::Path;
use std::process::Command;

use virl::demo_dataset::{generate, DemoSpec};
use virl::{load_videos, PretrainOptions, Pretrainer, RewardModel, TrainVideo, VideoFilter, VirlConfig, VirlError};
use virl_envs::{Embodiment, Variant};

fn dataset(dir: &Path) {
    let spec = DemoSpec {
        embodiments: vec![Embodiment::ShortStick, Embodiment::LongStick, Embodiment::Gripper],
        debris: vec![1],
        variant: Variant::Standard,
        episodes: 3,
        valid_fraction: 0.34,
        size: 48,
        seed: 2,
        max_steps: None,
    };
    generate(dir, &spec, &|_, _| {}).expect("dataset");
}

fn videos(dir: &Path, split: &str, embodiments: &[&str]) -> Vec<TrainVideo> {
    let filter = VideoFilter {
        split: split.into(),
        embodiments: embodiments.iter().map(|s| s.to_string()).collect(),
        ..VideoFilter::default()
    };
    load_videos(dir, &filter, 32).expect("load")
}

fn params(t: &Pretrainer) -> Vec<(String, Vec<f32>)> {
    let data = t.checkpoint().varmap.data().lock().unwrap();
    let mut v: Vec<(String, Vec<f32>)> =
        data.iter().map(|(k, v)| (k.clone(), v.as_tensor().flatten_all().unwrap().to_vec1().unwrap())).collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

fn opts(steps: usize) -> PretrainOptions {
    PretrainOptions { steps, eval_every: 2, checkpoint_every: 1, ..PretrainOptions::default() }
}

#[test]
fn loading_filters_resizes_and_keeps_boxes_in_the_new_pixels() {
    let data = tempfile::tempdir().unwrap();
    dataset(data.path());
    let train = videos(data.path(), "train", &["short-stick", "LONGSTICK"]);
    assert_eq!(train.len(), 4, "two train videos of each of the two embodiments");
    assert!(train.iter().all(|v| v.size_px == 32 && v.debris == 1 && v.embodiment != "gripper"));
    let v = &train[0];
    assert_eq!(v.frames.len(), v.len() * 32 * 32 * 3);
    // the goal strip spans the frame's width: after resizing it still does
    let goal = v.boxes[0].iter().find(|b| b.class == virl::ObjectClass::Goal).unwrap();
    assert!(goal.bbox_xyxy_px[2] > 28.0 && goal.bbox_xyxy_px[2] <= 32.0, "{:?}", goal.bbox_xyxy_px);
    let none =
        load_videos(data.path(), &VideoFilter { split: "train".into(), debris: vec![5], ..VideoFilter::default() }, 32);
    assert!(matches!(none, Err(VirlError::Dataset(m)) if m.contains("no videos match")));
}

#[test]
fn an_interrupted_run_resumes_bit_for_bit_and_refuses_another_run() {
    let data = tempfile::tempdir().unwrap();
    dataset(data.path());
    let train = videos(data.path(), "train", &["shortstick", "longstick"]);
    let valid = videos(data.path(), "valid", &["shortstick", "longstick"]);
    let cfg = VirlConfig::tiny();

    let straight = tempfile::tempdir().unwrap();
    let mut a = Pretrainer::start(straight.path(), &cfg, 7, "data", None).unwrap();
    a.run(&train, &valid, &opts(4), &mut |_| {}).unwrap();

    let interrupted = tempfile::tempdir().unwrap();
    let mut b = Pretrainer::start(interrupted.path(), &cfg, 7, "data", None).unwrap();
    b.run(&train, &valid, &opts(2), &mut |_| {}).unwrap();
    drop(b);
    // a crashed run may have logged a step past its state: resuming drops that row
    let log = interrupted.path().join(Pretrainer::LOG_FILE);
    let mut text = std::fs::read_to_string(&log).unwrap();
    text.push_str("3,9,9,9,,1\n");
    std::fs::write(&log, text).unwrap();
    let mut b = Pretrainer::start(interrupted.path(), &cfg, 7, "data", None).unwrap();
    assert_eq!(b.step(), 2);
    assert_eq!(std::fs::read_to_string(&log).unwrap().lines().count(), 3, "header + 2 steps");
    b.run(&train, &valid, &opts(4), &mut |_| {}).unwrap();
    assert_eq!(params(&a), params(&b), "resumed parameters differ from an uninterrupted run");
    let rows_a = std::fs::read_to_string(straight.path().join(Pretrainer::LOG_FILE)).unwrap();
    let rows_b = std::fs::read_to_string(&log).unwrap();
    let losses = |t: &str| t.lines().skip(1).map(|l| l.split(',').nth(1).unwrap().to_string()).collect::<Vec<_>>();
    assert_eq!(losses(&rows_a), losses(&rows_b));
    assert_eq!(losses(&rows_a).len(), 4);

    // another seed, data or config in the same folder is refused, and the folder is untouched
    let before = std::fs::read(interrupted.path().join(Pretrainer::STATE_FILE)).unwrap();
    for (seed, tag, lr) in [(8, "data", 1e-3), (7, "other", 1e-3), (7, "data", 5e-4)] {
        let mut c = cfg.clone();
        c.pretrain.learning_rate = lr;
        let err = Pretrainer::start(interrupted.path(), &c, seed, tag, None).unwrap_err();
        assert!(err.to_string().contains("holds another run"), "{err}");
    }
    assert_eq!(before, std::fs::read(interrupted.path().join(Pretrainer::STATE_FILE)).unwrap());

    // a truncated state file is a clear error, not a panic
    let state = interrupted.path().join(Pretrainer::STATE_FILE);
    std::fs::write(&state, &before[..before.len() / 2]).unwrap();
    let err = Pretrainer::start(interrupted.path(), &cfg, 7, "data", None).unwrap_err();
    assert!(matches!(err, VirlError::CheckpointCorrupt { .. }), "{err}");
}

#[test]
fn the_encoder_folder_loads_back_and_scores_starts_near_minus_one() {
    let data = tempfile::tempdir().unwrap();
    dataset(data.path());
    let train = videos(data.path(), "train", &["shortstick", "longstick"]);
    let out = tempfile::tempdir().unwrap();
    let mut t = Pretrainer::start(out.path(), &VirlConfig::tiny(), 1, "d", None).unwrap();
    let fitted = t.run(&train, &[], &opts(2), &mut |_| {}).unwrap();
    let mut loaded = RewardModel::load(out.path()).unwrap();
    assert_eq!(loaded.reward, fitted.reward);
    // by construction of the scale: the training starts average -1, their ends are near the goal
    let (mut first, mut last) = (0.0, 0.0);
    for v in &train {
        let r = loaded.rewards(&v.frames, 32, 32, &v.boxes).unwrap();
        first += f64::from(r[0]) / train.len() as f64;
        last += f64::from(r[r.len() - 1]) / train.len() as f64;
    }
    assert!((first + 1.0).abs() < 1e-3, "mean first-frame reward {first}");
    assert!(last > first, "last {last} vs first {first}");
    // frames of another size are resized: 48 px frames give the 32 px result
    let raw = virl::demo_dataset::read_video(&data.path().join(&train[0].name)).unwrap();
    let boxes48: Vec<Vec<virl::ObjectBox>> =
        raw.annotations.unwrap().objects.iter().map(|f| f.iter().map(virl::object_box).collect()).collect();
    let r48 = loaded.rewards(&raw.frames, 48, 48, &boxes48).unwrap();
    let r32 = loaded.rewards(&train[0].frames, 32, 32, &train[0].boxes).unwrap();
    assert_eq!(r48, r32);

    // broken folders are typed errors naming the file
    std::fs::write(out.path().join(RewardModel::REWARD_FILE), "{\"format\":\"virl-reward-v1\"}").unwrap();
    let err = RewardModel::load(out.path()).unwrap_err();
    assert!(err.to_string().contains("reward.json"), "{err}");
    std::fs::remove_file(out.path().join(RewardModel::REWARD_FILE)).unwrap();
    assert!(matches!(RewardModel::load(out.path()), Err(VirlError::Io { .. })));
    assert!(RewardModel::load(out.path().join("nope")).is_err());
}

fn virl_cmd(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_virl")).args(args).output().expect("run virl");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn the_command_line_trains_resumes_and_evaluates() {
    let data = tempfile::tempdir().unwrap();
    dataset(data.path());
    let d = data.path().to_str().unwrap();
    let out = tempfile::tempdir().unwrap();
    let o = out.path().to_str().unwrap();
    let base = ["pretrain", "--data", d, "--holdout", "gripper", "--preset", "tiny", "--out", o, "--eval-every", "2"];
    let (ok, stdout, stderr) = virl_cmd(&[&base[..], &["--steps", "2"]].concat());
    assert!(ok, "{stderr}");
    let s: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(s["steps"], 2);
    assert_eq!(s["embodiments"], serde_json::json!(["shortstick", "longstick"]));
    assert!(s["valid_kendall_tau"].as_f64().is_some());
    let (ok, stdout, stderr) = virl_cmd(&[&base[..], &["--steps", "3"]].concat());
    assert!(ok, "{stderr}");
    let s: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(s["resumed_at"], 2, "a longer --steps continues the run");

    let (ok, stdout, stderr) = virl_cmd(&[
        "eval-reward",
        "--encoder",
        o,
        "--data",
        d,
        "--embodiments",
        "gripper",
        "--json",
        "--random-rollouts",
        "1",
        "--rollout-debris",
        "1",
    ]);
    assert!(ok, "{stderr}");
    let e: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(e["videos"], 3);
    for key in ["kendall_tau", "spearman_reward_time", "last_above_first"] {
        let v = e[key].as_f64().unwrap_or_else(|| panic!("{key} missing: {e}"));
        assert!((-1.0..=1.0).contains(&v), "{key} = {v}");
    }
    assert!(e.get("corr_reward_score_random").is_some());
    assert_eq!(e["random_rollout_env"], "gripper 1 debris");

    // a pure-Rust rollout scored by the encoder: the expert ends with a higher reward than it
    // starts with on this one-debris layout, and the env's return is reported beside it
    let (ok, stdout, stderr) = virl_cmd(&[
        "rollout",
        "--encoder",
        o,
        "--embodiment",
        "shortstick",
        "--debris",
        "1",
        "--episodes",
        "2",
        "--policy",
        "expert",
    ]);
    assert!(ok, "{stderr}");
    let r: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(r["episodes"], 2);
    assert_eq!(r["per_episode"].as_array().unwrap().len(), 2);
    assert!(r["mean_final_eval_score"].as_f64().unwrap() > 0.9, "{r}");
    assert!(r["mean_env_return"].as_f64().is_some() && r["mean_learned_return"].as_f64().is_some());
    let (ok, _, stderr) = virl_cmd(&["rollout", "--encoder", o, "--policy", "clever"]);
    assert!(!ok && stderr.contains("clever"), "{stderr}");

    // bad arguments are clear errors
    let (ok, _, stderr) = virl_cmd(&["pretrain", "--data", d, "--holdout", "robot", "--out", o]);
    assert!(!ok && stderr.contains("robot"), "{stderr}");
    let (ok, _, stderr) = virl_cmd(&["eval-reward", "--encoder", d, "--data", d]);
    assert!(!ok && stderr.contains("encoder.safetensors"), "{stderr}");
}
