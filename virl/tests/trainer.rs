//! The pretraining loop on real simulator videos, for every method: an interrupted run resumes
//! bit for bit, a folder never mixes two runs, the log follows the state and the objective's
//! terms, the encoder folder loads back, and the command-line tool trains, resumes and evaluates.

use std::path::Path;
use std::process::Command;

use virl::demo_dataset::{generate, DemoSpec};
use virl::{
    load_videos, MethodConfig, MethodName, Preset, PretrainOptions, Pretrainer, RewardModel, TrainSchedule, TrainVideo,
    VideoFilter, VirlError,
};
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

fn opts() -> PretrainOptions {
    PretrainOptions { eval_every: 2, checkpoint_every: 1, ..PretrainOptions::default() }
}

/// A method's tiny model and a schedule of `steps` steps.
fn tiny(method: MethodName, steps: usize) -> (MethodConfig, TrainSchedule) {
    let schedule = TrainSchedule { steps, ..TrainSchedule::preset(method, Preset::Tiny) };
    (MethodConfig::preset(method, Preset::Tiny), schedule)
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
fn every_method_resumes_bit_for_bit_and_refuses_another_run() {
    let data = tempfile::tempdir().unwrap();
    dataset(data.path());
    let train = videos(data.path(), "train", &["shortstick", "longstick"]);
    let valid = videos(data.path(), "valid", &["shortstick", "longstick"]);
    for method in MethodName::ALL {
        resumes_bit_for_bit(method, &train, &valid);
    }
}

fn resumes_bit_for_bit(method: MethodName, train: &[TrainVideo], valid: &[TrainVideo]) {
    let (mut cfg, four) = tiny(method, 4);
    cfg.fit_to_videos(train).unwrap(); // GraphIRL's fixed count: agent + 1 debris
    if method == MethodName::Graphirl {
        let mut unfitted =
            Pretrainer::start(tempfile::tempdir().unwrap().path(), &tiny(method, 1).0, &four, 7, "d", None).unwrap();
        assert!(matches!(unfitted.train_step(train), Err(VirlError::NotApplicable(_))), "4 nodes vs 2-object frames");
    }
    let (_, two) = tiny(method, 2);

    let straight = tempfile::tempdir().unwrap();
    let mut a = Pretrainer::start(straight.path(), &cfg, &four, 7, "data", None).unwrap();
    a.run(train, valid, &opts(), &mut |_| {}).unwrap();

    let interrupted = tempfile::tempdir().unwrap();
    let mut b = Pretrainer::start(interrupted.path(), &cfg, &two, 7, "data", None).unwrap();
    b.run(train, valid, &opts(), &mut |_| {}).unwrap();
    drop(b);
    // the log's columns are the objective's terms
    let log = interrupted.path().join(Pretrainer::LOG_FILE);
    let header = std::fs::read_to_string(&log).unwrap().lines().next().unwrap().to_string();
    let terms = header.split(',').count() - 4;
    assert!(header.starts_with("step,loss,") && header.ends_with(",valid_kendall_tau,seconds"), "{header}");
    // a crashed run may have logged a step past its state: resuming drops that row
    let mut text = std::fs::read_to_string(&log).unwrap();
    text.push_str(&format!("3,9{},,1\n", ",9".repeat(terms)));
    std::fs::write(&log, text).unwrap();
    let mut b = Pretrainer::start(interrupted.path(), &cfg, &four, 7, "data", None).unwrap();
    assert_eq!(b.step(), 2);
    assert_eq!(std::fs::read_to_string(&log).unwrap().lines().count(), 3, "{method}: header + 2 steps");
    b.run(train, valid, &opts(), &mut |_| {}).unwrap();
    assert_eq!(params(&a), params(&b), "{method}: resumed parameters differ from an uninterrupted run");
    let rows_a = std::fs::read_to_string(straight.path().join(Pretrainer::LOG_FILE)).unwrap();
    let rows_b = std::fs::read_to_string(&log).unwrap();
    let losses = |t: &str| t.lines().skip(1).map(|l| l.split(',').nth(1).unwrap().to_string()).collect::<Vec<_>>();
    assert_eq!(losses(&rows_a), losses(&rows_b));
    assert_eq!(losses(&rows_a).len(), 4);

    // another seed, data, schedule or method in the same folder is refused, the folder untouched
    let before = std::fs::read(interrupted.path().join(Pretrainer::STATE_FILE)).unwrap();
    let other = MethodName::ALL.into_iter().find(|m| *m != method).unwrap();
    let slower = TrainSchedule { learning_rate: four.learning_rate / 2.0, ..four.clone() };
    let cases = [
        (cfg.clone(), four.clone(), 8, "data", "seed 7, not 8"),
        (cfg.clone(), four.clone(), 7, "other", "data \"data\", not \"other\""),
        (cfg.clone(), slower, 7, "data", "another schedule"),
        (MethodConfig::preset(other, Preset::Tiny), four.clone(), 7, "data", "method"),
    ];
    for (c, s, seed, tag, what) in cases {
        let err = Pretrainer::start(interrupted.path(), &c, &s, seed, tag, None).unwrap_err();
        assert!(err.to_string().contains("holds another run") && err.to_string().contains(what), "{method}: {err}");
    }
    assert_eq!(before, std::fs::read(interrupted.path().join(Pretrainer::STATE_FILE)).unwrap());

    // a truncated state file is a clear error, not a panic
    let state = interrupted.path().join(Pretrainer::STATE_FILE);
    std::fs::write(&state, &before[..before.len() / 2]).unwrap();
    let err = Pretrainer::start(interrupted.path(), &cfg, &four, 7, "data", None).unwrap_err();
    assert!(matches!(err, VirlError::CheckpointCorrupt { .. }), "{err}");
}

#[test]
fn the_encoder_folder_loads_back_and_scores_starts_near_minus_one() {
    let data = tempfile::tempdir().unwrap();
    dataset(data.path());
    let train = videos(data.path(), "train", &["shortstick", "longstick"]);
    let out = tempfile::tempdir().unwrap();
    let (cfg, schedule) = tiny(MethodName::Virl, 2);
    let mut t = Pretrainer::start(out.path(), &cfg, &schedule, 1, "d", None).unwrap();
    let fitted = t.run(&train, &[], &opts(), &mut |_| {}).unwrap();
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

    // a folder of another method than asked for, and a folder whose two files disagree, are
    // encoder errors naming both methods
    let err = RewardModel::open_method(out.path().to_str().unwrap(), MethodName::Xirl).unwrap_err();
    assert!(matches!(&err, VirlError::Encoder(m) if m.contains("virl encoder, not xirl")), "{err}");
    // the VIRL reward takes either graph; the agent-free one asks for its own
    let no_agent = tempfile::tempdir().unwrap();
    let (ncfg, ns) = tiny(MethodName::VirlNoAgent, 1);
    Pretrainer::start(no_agent.path(), &ncfg, &ns, 1, "d", None)
        .unwrap()
        .run(&train, &[], &opts(), &mut |_| {})
        .unwrap();
    let folder = no_agent.path().to_str().unwrap();
    assert_eq!(RewardModel::open_method(folder, MethodName::Virl).unwrap().method(), MethodName::VirlNoAgent);
    let err = RewardModel::open_method(out.path().to_str().unwrap(), MethodName::VirlNoAgent).unwrap_err();
    assert!(matches!(&err, VirlError::Encoder(m) if m.contains("virl encoder, not virl-no-agent")), "{err}");
    assert!(RewardModel::open_method(folder, MethodName::Xirl).is_err());
    let other = tempfile::tempdir().unwrap();
    let (xcfg, xs) = tiny(MethodName::Xirl, 1);
    Pretrainer::start(other.path(), &xcfg, &xs, 1, "d", None).unwrap().run(&train, &[], &opts(), &mut |_| {}).unwrap();
    let mixed = tempfile::tempdir().unwrap();
    std::fs::copy(other.path().join(RewardModel::ENCODER_FILE), mixed.path().join(RewardModel::ENCODER_FILE)).unwrap();
    std::fs::copy(out.path().join(RewardModel::REWARD_FILE), mixed.path().join(RewardModel::REWARD_FILE)).unwrap();
    let err = RewardModel::load(mixed.path()).unwrap_err();
    assert!(
        matches!(&err, VirlError::Encoder(m) if m.contains("records a virl model") && m.contains("holds xirl")),
        "{err}"
    );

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
fn the_command_line_trains_resumes_and_evaluates_every_method() {
    let data = tempfile::tempdir().unwrap();
    dataset(data.path());
    let d = data.path().to_str().unwrap();
    for method in MethodName::ALL {
        let out = tempfile::tempdir().unwrap();
        let o = out.path().to_str().unwrap();
        let m = method.as_str();
        let base = [
            "pretrain",
            "--data",
            d,
            "--method",
            m,
            "--holdout",
            "gripper",
            "--preset",
            "tiny",
            "--out",
            o,
            "--eval-every",
            "2",
        ];
        let (ok, stdout, stderr) = virl_cmd(&[&base[..], &["--steps", "2"]].concat());
        assert!(ok, "{m}: {stderr}");
        let s: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
        assert_eq!((s["steps"].as_u64(), s["method"].as_str()), (Some(2), Some(m)));
        assert_eq!(s["embodiments"], serde_json::json!(["shortstick", "longstick"]));
        assert!(s["valid_kendall_tau"].as_f64().is_some());
        let (ok, stdout, stderr) = virl_cmd(&[&base[..], &["--steps", "3"]].concat());
        assert!(ok, "{stderr}");
        let s: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
        assert_eq!(s["resumed_at"], 2, "{m}: a longer --steps continues the run");

        let (ok, stdout, stderr) = virl_cmd(&[
            "eval-reward",
            "--encoder",
            o,
            "--data",
            d,
            "--embodiments",
            "gripper",
            "--random-rollouts",
            "1",
            "--expert-rollouts",
            "1",
            "--partial-progress",
            "1",
            "--rollout-debris",
            "1",
        ]);
        assert!(ok, "{m}: {stderr}");
        let e: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
        assert_eq!((e["videos"].as_u64(), e["method"].as_str()), (Some(3), Some(m)));
        for key in ["kendall_tau", "spearman_reward_time", "last_above_first"] {
            let v = e[key].as_f64().unwrap_or_else(|| panic!("{key} missing: {e}"));
            assert!((-1.0..=1.0).contains(&v), "{key} = {v}");
        }
        assert_eq!(e["env"], "gripper 1 debris (standard)");
        assert_eq!(e["random_rollouts"]["episodes"], 1);
        assert!(e["expert_rollouts"]["corr_reward_env_reward"].is_number(), "{e}");
        // one layout, k = 0 and 1: the expert reaches both targets on one debris
        let p = &e["partial_progress"];
        assert_eq!((p["episodes"].as_u64(), p["reached_target"].as_u64()), (Some(2), Some(2)), "{p}");
        assert_eq!(p["episodes_per_k"], serde_json::json!([1, 1]));

        // the same encoder in the log form, refitted on the videos it was trained on
        let log_dir = tempfile::tempdir().unwrap();
        let lo = log_dir.path().join("log");
        let lo = lo.to_str().unwrap();
        let (ok, stdout, stderr) = virl_cmd(&["fit-reward", "--encoder", o, "--form", "log_squared", "--out", lo]);
        assert!(ok, "{m}: {stderr}");
        let f: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
        assert_eq!((f["form"].as_str(), f["previous"]["form"].as_str()), (Some("log_squared"), Some("squared")));
        assert_eq!(f["embodiments"], serde_json::json!(["shortstick", "longstick"]), "{f}");
        assert!((f["mean_first_reward"].as_f64().unwrap() + 1.0).abs() < 1e-5, "{f}");
        assert_eq!(RewardModel::load(lo).unwrap().reward.form, virl::RewardForm::LogSquared);
        let (ok, _, stderr) = virl_cmd(&["fit-reward", "--encoder", o, "--form", "squared", "--out", lo]);
        assert!(!ok && stderr.contains("already holds an encoder"), "{stderr}");

        // a pure-Rust rollout scored by the encoder: the expert succeeds on one debris, and the
        // env's return is reported beside the learned one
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
        assert_eq!((r["episodes"].as_u64(), r["method"].as_str()), (Some(2), Some(m)));
        assert_eq!(r["per_episode"].as_array().unwrap().len(), 2);
        assert!(r["mean_final_eval_score"].as_f64().unwrap() > 0.9, "{r}");
        assert!(r["mean_env_return"].as_f64().is_some() && r["mean_learned_return"].as_f64().is_some());

        // more debris than in training: GraphIRL's fixed count is not applicable, the others are
        let (ok, stdout, stderr) =
            virl_cmd(&["eval-reward", "--encoder", o, "--partial-progress", "1", "--rollout-debris", "2"]);
        assert!(ok, "{m}: {stderr}");
        let e: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
        assert_eq!(e["applicable"], method != MethodName::Graphirl, "{m}: {e}");
        if method == MethodName::Graphirl {
            assert!(e["reason"].as_str().unwrap().contains("fixed object count of 2"), "{e}");
        } else {
            assert_eq!(e["partial_progress"]["episodes"], 3);
        }
    }

    // bad arguments are clear errors
    let o = tempfile::tempdir().unwrap();
    let o = o.path().to_str().unwrap();
    let (ok, _, stderr) = virl_cmd(&["rollout", "--policy", "clever"]);
    assert!(!ok && stderr.contains("clever"), "{stderr}");
    let (ok, _, stderr) = virl_cmd(&["pretrain", "--data", d, "--method", "sirl", "--out", o]);
    assert!(!ok && stderr.contains("sirl") && stderr.contains("xirl"), "{stderr}");
    let (ok, _, stderr) = virl_cmd(&["pretrain", "--data", d, "--holdout", "robot", "--out", o]);
    assert!(!ok && stderr.contains("robot"), "{stderr}");
    let (ok, _, stderr) = virl_cmd(&["eval-reward", "--encoder", d, "--data", d]);
    assert!(!ok && stderr.contains("encoder.safetensors"), "{stderr}");
}
