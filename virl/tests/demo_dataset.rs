//! The demonstration dataset: replaying a stored video reproduces its frames, interrupted runs
//! resume, foreign folders are refused, and frames-only folders read.

use std::path::Path;
use virl::demo_dataset::{generate, read_video, DemoSpec};
use virl_envs::{Embodiment, SweepToGoalEnv, Variant};

fn spec() -> DemoSpec {
    DemoSpec {
        embodiments: vec![Embodiment::Gripper, Embodiment::LongStick],
        debris: vec![1, 2],
        variant: Variant::Standard,
        episodes: 3,
        valid_fraction: 0.34,
        size: 48,
        seed: 5,
        max_steps: None,
    }
}

fn no_progress(_: usize, _: usize) {}

#[test]
fn stored_videos_replay_exactly_in_the_simulator() {
    let dir = tempfile::tempdir().expect("tempdir");
    let m = generate(dir.path(), &spec(), &no_progress).expect("generate");
    assert_eq!(m.videos.len(), 2 * 2 * 3);
    assert_eq!(m.videos.iter().filter(|v| v.split == "valid").count(), 4, "one of three per group");
    for v in &m.videos {
        let path = dir.path().join(&v.split).join(v.embodiment.name()).join(&v.video_id);
        let video = read_video(&path).expect("read");
        let ann = video.annotations.as_ref().expect("annotations");
        assert_eq!(video.num_frames, v.frames);
        assert_eq!(video.hw, [48, 48]);
        assert_eq!(ann.actions.len() + 1, v.frames);
        assert_eq!(ann.final_eval_score, v.final_eval_score);
        // Independent of the writer: replay the recorded actions from the recorded seed.
        let mut env = SweepToGoalEnv::new(ann.env_config.clone()).expect("env");
        env.reset(Some(ann.env_seed));
        let fl = 48 * 48 * 3;
        for t in 0..v.frames {
            assert!(env.render(48).expect("render") == video.frames[t * fl..(t + 1) * fl], "{} frame {t}", v.video_id);
            assert_eq!(env.state(), ann.states[t]);
            assert_eq!(env.object_boxes(48), ann.objects[t]);
            if t + 1 < v.frames {
                let out = env.step(&ann.actions[t]).expect("step");
                assert_eq!(out.reward, ann.rewards[t]);
            }
        }
    }
    assert!(!dir.path().join(".partial").exists());
}

fn bytes(root: &Path, rel: &str) -> Vec<u8> {
    std::fs::read(root.join(rel)).expect(rel)
}

#[test]
fn an_interrupted_run_resumes_and_gives_the_same_dataset() {
    let (a, b) = (tempfile::tempdir().expect("tempdir"), tempfile::tempdir().expect("tempdir"));
    let full = generate(a.path(), &spec(), &no_progress).expect("generate");
    // An interrupted run in b: every video but one finished, that one half-written in .partial.
    let s = spec();
    generate(b.path(), &s, &no_progress).expect("generate");
    std::fs::remove_dir_all(b.path().join("train/gripper/2debris_00001")).expect("rm");
    let junk = b.path().join(".partial/train_gripper_2debris_00001");
    std::fs::create_dir_all(&junk).expect("mkdir");
    std::fs::write(junk.join("000000.png"), b"half").expect("write");
    let calls = std::sync::atomic::AtomicUsize::new(0);
    let resumed = generate(b.path(), &s, &|_, total| {
        assert_eq!(total, 12);
        calls.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    })
    .expect("resume");
    assert_eq!(calls.into_inner(), 12);
    assert_eq!(resumed, full, "same manifest");
    assert!(!b.path().join(".partial").exists(), "half-written video cleaned up");
    for rel in
        ["train/gripper/2debris_00001/annotations.json", "train/gripper/2debris_00001/000003.png", "manifest.json"]
    {
        assert_eq!(bytes(a.path(), rel), bytes(b.path(), rel), "{rel}");
    }
}

#[test]
fn folders_holding_something_else_are_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    generate(dir.path(), &spec(), &no_progress).expect("generate");
    let other = DemoSpec { seed: 6, ..spec() };
    let err = generate(dir.path(), &other, &no_progress).expect_err("different spec");
    assert!(err.to_string().contains("different dataset"), "{err}");
    let foreign = tempfile::tempdir().expect("tempdir");
    std::fs::write(foreign.path().join("notes.txt"), "mine").expect("write");
    let err = generate(foreign.path(), &spec(), &no_progress).expect_err("foreign folder");
    assert!(err.to_string().contains("not empty"), "{err}");
    for bad in [
        DemoSpec { episodes: 0, ..spec() },
        DemoSpec { valid_fraction: 1.0, ..spec() },
        DemoSpec { debris: vec![13], ..spec() },
    ] {
        assert!(generate(tempfile::tempdir().expect("tempdir").path(), &bad, &no_progress).is_err());
    }
}

fn write_png(path: &Path, w: u32, h: u32, value: u8) {
    let file = std::fs::File::create(path).expect("create");
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w, h);
    enc.set_color(png::ColorType::Rgb);
    enc.write_header().expect("header").write_image_data(&vec![value; (w * h * 3) as usize]).expect("data");
}

#[test]
fn frames_only_folders_read_and_bad_folders_are_errors() {
    let dir = tempfile::tempdir().expect("tempdir");
    for (i, v) in [10u8, 20, 30].iter().enumerate() {
        write_png(&dir.path().join(format!("{i:06}.png")), 8, 6, *v);
    }
    let video = read_video(dir.path()).expect("frames only");
    assert_eq!((video.num_frames, video.hw), (3, [6, 8]));
    assert!(video.annotations.is_none());
    assert_eq!(video.frames[8 * 6 * 3], 20, "frames in name order");
    std::fs::write(dir.path().join("annotations.json"), "{ not json").expect("write");
    assert!(read_video(dir.path()).expect_err("corrupt").to_string().contains("corrupt annotations"));
    std::fs::remove_file(dir.path().join("annotations.json")).expect("rm");
    write_png(&dir.path().join("000003.png"), 4, 4, 0);
    assert!(read_video(dir.path()).expect_err("sizes").to_string().contains("differs"));
    let empty = tempfile::tempdir().expect("tempdir");
    assert!(read_video(empty.path()).expect_err("empty").to_string().contains("no frames"));
}
