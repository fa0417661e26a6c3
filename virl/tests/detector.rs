//! The pixel detector against the simulator's ground-truth boxes, and on hand-made frames.
//!
//! The survey renders every embodiment with 1 to 6 debris at 64 and 112 px in every variant
//! (shapes and colours), over episodes driven by the scripted expert with random actions mixed
//! in (so debris get pushed, touch, cross the goal's edge and sit under the agent), and counts
//! the ground-truth objects found with IoU >= 0.5. `cargo test -p virl --test detector --
//! --nocapture` prints the table.

use virl::{
    DetectionFailure, FrameStatus, ObjectBox, ObjectClass, PixelDetector, PixelDetectorConfig, TrackingDetector,
    VirlError,
};
use virl_envs::{Colour, Embodiment, EnvConfig, Expert, ExpertConfig, Layout, SweepToGoalEnv, Variant};
use virl_rng::SeededRng;

fn iou(a: [f32; 4], b: [f32; 4]) -> f32 {
    let iw = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let ih = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let area = |r: [f32; 4]| (r[2] - r[0]) * (r[3] - r[1]);
    let inter = iw * ih;
    inter / (area(a) + area(b) - inter).max(1e-6)
}

fn max_err(a: [f32; 4], b: [f32; 4]) -> f32 {
    (0..4).map(|i| (a[i] - b[i]).abs()).fold(0.0, f32::max)
}

/// Whether two boxes, each grown by `pad` px, overlap.
fn near(a: [f32; 4], b: [f32; 4], pad: f32) -> bool {
    a[0] - pad < b[2] && b[0] - pad < a[2] && a[1] - pad < b[3] && b[1] - pad < a[3]
}

#[derive(Debug, Default, Clone, Copy)]
struct Tally {
    found: usize,
    total: usize,
    /// Among isolated objects: matched, and how many were within 1.5 px on every side.
    isolated: usize,
    isolated_tight: usize,
    worst_isolated_err: f32,
}

impl Tally {
    fn recall(&self) -> f64 {
        self.found as f64 / self.total.max(1) as f64
    }
    fn tight(&self) -> f64 {
        self.isolated_tight as f64 / self.isolated.max(1) as f64
    }
}

#[derive(Debug, Default)]
struct Survey {
    frames: usize,
    agent: Tally,
    debris: Tally,
    goal: Tally,
    /// Frames with two same-colour debris touching (grown boxes overlap), and among them the
    /// frames where the detector returned fewer debris than there are.
    same_colour_contact_frames: usize,
    same_colour_contact_merged: usize,
    /// Frames with exactly the right number of debris, agent and goal.
    complete_frames: usize,
    /// Per debris missed: (embodiment, size, touches agent, touches same-colour debris, in goal band).
    misses: Vec<String>,
    /// TrackingDetector with the debris count known, over the same frames.
    tracked_fell_back: usize,
    tracked_no_history: usize,
    /// Misses by embodiment, touching the agent, touching a same-colour debris.
    miss_kinds: std::collections::BTreeMap<String, usize>,
}

/// The simulator's boxes (tight for every shape, rotated stars included: `envs/tests/frames.rs`
/// checks them against the pixels).
fn ground_truth(env: &SweepToGoalEnv, size: u32) -> Vec<virl_envs::ObjectBox> {
    env.object_boxes(size)
}

fn score(s: &mut Survey, det: &[ObjectBox], gt: &[virl_envs::ObjectBox], size: u32, tag: &str) {
    use virl_envs::ObjectClass as C;
    s.frames += 1;
    let of = |c: ObjectClass| det.iter().filter(move |b| b.class == c).map(|b| b.bbox_xyxy_px);
    let gt_agent = gt.iter().find(|b| b.class == C::Agent).map(|b| b.bbox_xyxy_px).unwrap_or_default();
    let gt_debris: Vec<_> = gt.iter().filter(|b| b.class == C::Debris).collect();
    // Touching means within a pixel (the boxes are continuous, pixels are whole).
    let pad = 1.0;
    for (class, tally) in [(C::Agent, &mut s.agent), (C::Goal, &mut s.goal)] {
        let g = gt.iter().find(|b| b.class == class).map(|b| b.bbox_xyxy_px).unwrap_or_default();
        let want = if class == C::Agent { ObjectClass::Agent } else { ObjectClass::Goal };
        let best = of(want).map(|d| (iou(d, g), d)).max_by(|a, b| a.0.total_cmp(&b.0));
        tally.total += 1;
        if let Some((v, d)) = best.filter(|b| b.0 >= 0.5) {
            let _ = v;
            tally.found += 1;
            let isolated = class == C::Goal || !gt_debris.iter().any(|o| near(o.bbox_xyxy_px, g, pad));
            if isolated {
                tally.isolated += 1;
                let e = max_err(d, g);
                tally.worst_isolated_err = tally.worst_isolated_err.max(e);
                tally.isolated_tight += (e <= 1.5) as usize;
            }
        }
    }
    let mut used = vec![false; of(ObjectClass::Debris).count()];
    let dets: Vec<_> = of(ObjectClass::Debris).collect();
    let mut contact = false;
    for (k, g) in gt_debris.iter().enumerate() {
        let gb = g.bbox_xyxy_px;
        let same_colour_touch =
            gt_debris.iter().enumerate().any(|(j, o)| j != k && o.colour == g.colour && near(o.bbox_xyxy_px, gb, pad));
        let touches_agent = near(gt_agent, gb, pad);
        contact |= same_colour_touch;
        s.debris.total += 1;
        let best =
            (0..dets.len()).filter(|&j| !used[j]).map(|j| (iou(dets[j], gb), j)).max_by(|a, b| a.0.total_cmp(&b.0));
        match best.filter(|b| b.0 >= 0.5) {
            Some((_, j)) => {
                used[j] = true;
                s.debris.found += 1;
                let touches_other = gt_debris.iter().enumerate().any(|(i, o)| i != k && near(o.bbox_xyxy_px, gb, pad));
                if !touches_agent && !touches_other {
                    s.debris.isolated += 1;
                    let e = max_err(dets[j], gb);
                    s.debris.worst_isolated_err = s.debris.worst_isolated_err.max(e);
                    s.debris.isolated_tight += (e <= 1.5) as usize;
                }
            }
            None => {
                let key = format!(
                    "{} agent={} same_colour={}",
                    tag.split(' ').next().unwrap_or(""),
                    touches_agent as u8,
                    same_colour_touch as u8
                );
                *s.miss_kinds.entry(key).or_default() += 1;
                s.misses.push(format!(
                    "{tag} size {size} debris {k} {:?} gt {gb:?} touches_agent {touches_agent} same_colour_touch \
                 {same_colour_touch} best {best:?}",
                    g.colour
                ))
            }
        }
    }
    if contact {
        s.same_colour_contact_frames += 1;
        s.same_colour_contact_merged += (dets.len() < gt_debris.len()) as usize;
    }
    let complete =
        of(ObjectClass::Agent).count() == 1 && of(ObjectClass::Goal).count() == 1 && dets.len() == gt_debris.len();
    s.complete_frames += complete as usize;
}

/// One episode: the expert acts, with a random action instead every so often; every `every`-th
/// frame is scored.
fn episode(s: &mut Survey, det: &PixelDetector, cfg: EnvConfig, seed: u64, size: u32, every: u32) {
    let tag = format!("{} {} n={} seed {seed}", cfg.embodiment, cfg.variant, cfg.num_debris);
    let mut env = SweepToGoalEnv::new(cfg).expect("env");
    env.reset(Some(seed));
    let mut expert = Expert::new(ExpertConfig { seed, ..ExpertConfig::default() });
    let mut rng = SeededRng::seed(seed ^ 0x5eed);
    let mut action = vec![0.0f32; env.spec().action_dim];
    let mut frame = vec![0u8; (size * size * 3) as usize];
    let mut tracker = TrackingDetector::new(det.clone()).with_expected_debris(env.spec().num_debris);
    loop {
        if env.steps().is_multiple_of(every) {
            env.render_into(size, &mut frame).expect("render");
            let boxes = det.detect(&frame, size as usize, size as usize).expect("detect");
            tracker.detect(&frame, size as usize, size as usize).expect("track");
            score(s, &boxes, &ground_truth(&env, size), size, &tag);
        }
        if env.is_over() {
            break;
        }
        expert.act(&env, &mut action);
        if rng.unit_f32() < 0.3 {
            action.iter_mut().for_each(|a| *a = rng.uniform(-1.0, 1.0));
        }
        env.step(&action).expect("step");
    }
    let st = tracker.stats();
    s.tracked_fell_back += st.fell_back;
    s.tracked_no_history += st.no_history;
}

fn configs() -> Vec<EnvConfig> {
    let mut out = Vec::new();
    for &embodiment in Embodiment::ALL {
        for n in 1..=6 {
            for &variant in Variant::ALL {
                if variant == Variant::SameShape && n < 2 {
                    continue;
                }
                out.push(EnvConfig {
                    embodiment,
                    num_debris: n,
                    variant,
                    layout: Layout::Random,
                    same_shape_k: 1,
                    ..EnvConfig::default()
                });
            }
        }
    }
    out
}

fn survey(size: u32, episodes: u64, every: u32) -> Survey {
    let det = PixelDetector::default();
    let mut s = Survey::default();
    for (c, cfg) in configs().into_iter().enumerate() {
        for e in 0..episodes {
            episode(&mut s, &det, cfg.clone(), 1000 * c as u64 + e, size, every);
        }
    }
    s
}

fn report(size: u32, s: &Survey) {
    println!(
        "{{\"size\": {size}, \"frames\": {}, \"complete_frames\": {:.4}, \"agent\": [{}, {}, {:.4}], \"debris\": [{}, \
         {}, {:.4}], \"goal\": [{}, {}, {:.4}], \"isolated_within_1.5px\": {{\"agent\": {:.4}, \"debris\": {:.4}, \
         \"goal\": {:.4}}}, \"worst_isolated_err_px\": [{:.2}, {:.2}, {:.2}], \"same_colour_contact_frames\": {}, \
         \"merged_in_those\": {}, \"tracker_fell_back\": {}, \"tracker_no_history\": {}}}",
        s.frames,
        s.complete_frames as f64 / s.frames as f64,
        s.agent.found,
        s.agent.total,
        s.agent.recall(),
        s.debris.found,
        s.debris.total,
        s.debris.recall(),
        s.goal.found,
        s.goal.total,
        s.goal.recall(),
        s.agent.tight(),
        s.debris.tight(),
        s.goal.tight(),
        s.agent.worst_isolated_err,
        s.debris.worst_isolated_err,
        s.goal.worst_isolated_err,
        s.same_colour_contact_frames,
        s.same_colour_contact_merged,
        s.tracked_fell_back,
        s.tracked_no_history,
    );
    println!("  misses by kind: {:?}", s.miss_kinds);
    for m in s.misses.iter().take(8) {
        println!("  miss: {m}");
    }
}

fn check(size: u32, s: &Survey) {
    report(size, s);
    assert!(s.agent.recall() >= 0.99, "agent recall {} at {size} px", s.agent.recall());
    assert!(s.goal.recall() >= 0.99, "goal recall {} at {size} px", s.goal.recall());
    assert!(s.debris.recall() >= 0.95, "debris recall {} at {size} px", s.debris.recall());
    for (name, t) in [("agent", &s.agent), ("debris", &s.debris), ("goal", &s.goal)] {
        assert!(t.tight() >= 0.99, "{name}: {} of isolated boxes within 1.5 px at {size} px", t.tight());
    }
}

#[test]
fn recall_against_ground_truth_at_64_px() {
    check(64, &survey(64, 2, 4));
}

#[test]
fn recall_against_ground_truth_at_112_px() {
    check(112, &survey(112, 2, 4));
}

#[test]
fn the_palette_is_the_simulators() {
    let cfg = PixelDetectorConfig::default();
    for (k, &c) in Colour::ALL.iter().enumerate() {
        let (fill, outline) = virl_envs::colour_of_debris(c);
        assert_eq!((cfg.debris[k].fill, cfg.debris[k].outline), (fill, outline), "{c}");
        let (fill, outline) = virl_envs::colour_of_goal(c);
        assert_eq!((cfg.goal[k].fill, cfg.goal[k].outline), (fill, outline), "{c}");
    }
}

// Hand-made frames.

const FLOOR: [u8; 3] = [255, 255, 255];
const ROBOT: [u8; 3] = [162, 163, 175];
const PUPIL: [u8; 3] = [26, 26, 26];
const RED: ([u8; 3], [u8; 3]) = ([245, 129, 165], [243, 94, 141]);
const BLUE: ([u8; 3], [u8; 3]) = ([135, 185, 211], [110, 170, 202]);
const GOAL_RED: [u8; 3] = [250, 190, 209];

struct Canvas {
    w: usize,
    h: usize,
    px: Vec<u8>,
}

impl Canvas {
    fn new(w: usize, h: usize) -> Self {
        Self { w, h, px: FLOOR.repeat(w * h) }
    }
    fn rect(&mut self, [x0, y0, x1, y1]: [usize; 4], c: [u8; 3]) -> &mut Self {
        for y in y0..y1 {
            for x in x0..x1 {
                self.px[(y * self.w + x) * 3..][..3].copy_from_slice(&c);
            }
        }
        self
    }
    /// An outlined rectangle (1 px outline).
    fn shape(&mut self, b: [usize; 4], (fill, outline): ([u8; 3], [u8; 3])) -> &mut Self {
        self.rect(b, outline).rect([b[0] + 1, b[1] + 1, b[2] - 1, b[3] - 1], fill)
    }
    /// Two shapes of one colour as the renderer draws them: both outlines, then both fills.
    fn overlapping(&mut self, a: [usize; 4], b: [usize; 4], (fill, outline): ([u8; 3], [u8; 3])) -> &mut Self {
        self.rect(a, outline).rect(b, outline);
        self.rect([a[0] + 1, a[1] + 1, a[2] - 1, a[3] - 1], fill).rect([b[0] + 1, b[1] + 1, b[2] - 1, b[3] - 1], fill)
    }
    fn detect(&self) -> Vec<ObjectBox> {
        PixelDetector::default().detect(&self.px, self.h, self.w).expect("detect")
    }
}

fn summary(boxes: &[ObjectBox]) -> Vec<(u32, ObjectClass, [f32; 4])> {
    boxes.iter().map(|b| (b.id, b.class, b.bbox_xyxy_px)).collect()
}

#[test]
fn an_empty_floor_has_no_objects() {
    assert!(Canvas::new(20, 10).detect().is_empty());
    let mut c = Canvas::new(4, 4);
    c.px.iter_mut().for_each(|v| *v = 7); // a colour not in the palette
    assert!(c.detect().is_empty());
}

#[test]
fn wrong_lengths_and_empty_frames_are_input_errors() {
    let det = PixelDetector::default();
    for (len, h, w) in [(10, 2, 2), (12, 2, 2 + 1), (0, 0, 0), (0, 0, 5), (3, usize::MAX, 2)] {
        assert!(matches!(det.detect(&vec![0u8; len], h, w), Err(VirlError::InvalidInput(_))), "{len} {h} {w}");
    }
    let mut t = TrackingDetector::default();
    assert!(matches!(t.detect(&[0u8; 5], 1, 2), Err(VirlError::InvalidInput(_))));
    assert_eq!(t.stats().frames, 0, "an input error counts no frame");
    assert!(matches!(t.detect_video(&[0u8; 13], 2, 2), Err(VirlError::InvalidInput(_))));
}

#[test]
fn separate_blobs_come_out_in_order_with_the_agent_merged() {
    let mut c = Canvas::new(40, 30);
    c.rect([0, 0, 40, 6], GOAL_RED) // a goal strip without outline
        .shape([25, 15, 31, 21], RED) // debris right
        .shape([4, 20, 10, 26], BLUE) // debris left
        .rect([12, 10, 20, 14], ROBOT) // agent body...
        .rect([21, 11, 22, 12], PUPIL); // ...and a pupil one pixel away
    let boxes = c.detect();
    assert_eq!(
        summary(&boxes),
        vec![
            (0, ObjectClass::Agent, [12.0, 10.0, 22.0, 14.0]),
            (1, ObjectClass::Debris, [4.0, 20.0, 10.0, 26.0]),
            (2, ObjectClass::Debris, [25.0, 15.0, 31.0, 21.0]),
            (3, ObjectClass::Goal, [0.0, 0.0, 40.0, 6.0]),
        ]
    );
    // Touching debris stay apart: different colours, and the same colour while an outline
    // separates the fills; one colour overlapping so that the fills meet is one blob.
    let debris = |c: &Canvas| c.detect().into_iter().filter(|b| b.class == ObjectClass::Debris).count();
    let mut c = Canvas::new(30, 20);
    c.rect([0, 0, 8, 6], ROBOT).shape([10, 10, 16, 16], RED).shape([16, 10, 22, 16], BLUE);
    assert_eq!(debris(&c), 2);
    let mut c = Canvas::new(30, 20);
    c.rect([0, 0, 8, 6], ROBOT).shape([10, 10, 16, 16], RED).shape([16, 10, 22, 16], RED);
    assert_eq!(debris(&c), 2);
    let mut c = Canvas::new(30, 20);
    c.rect([0, 0, 8, 6], ROBOT).overlapping([10, 10, 16, 16], [14, 10, 20, 16], RED);
    assert_eq!(debris(&c), 1);
    // Specks below min_area_px are ignored.
    let mut c = Canvas::new(10, 10);
    c.rect([2, 2, 4, 3], RED.0);
    assert!(c.detect().is_empty());
}

#[test]
fn a_debris_across_the_goal_outline_is_one_box_and_the_outline_is_the_goal() {
    // Goal: red fill with an outline of the red debris fill colour; a red debris across its
    // bottom edge.
    let mut c = Canvas::new(40, 30);
    c.rect([0, 0, 40, 10], RED.0).rect([1, 1, 39, 9], GOAL_RED).shape([15, 6, 22, 13], RED).rect([2, 20, 8, 24], ROBOT);
    let boxes = c.detect();
    assert_eq!(
        summary(&boxes),
        vec![
            (0, ObjectClass::Agent, [2.0, 20.0, 8.0, 24.0]),
            (1, ObjectClass::Debris, [15.0, 6.0, 22.0, 13.0]),
            (2, ObjectClass::Goal, [0.0, 0.0, 40.0, 10.0]),
        ]
    );
}

#[test]
fn a_debris_cut_in_two_by_the_agent_is_one_box() {
    let mut c = Canvas::new(64, 64);
    c.shape([20, 20, 28, 28], RED).rect([10, 23, 40, 25], ROBOT);
    let boxes = c.detect();
    assert_eq!(
        summary(&boxes),
        vec![(0, ObjectClass::Agent, [10.0, 23.0, 40.0, 25.0]), (1, ObjectClass::Debris, [20.0, 20.0, 28.0, 28.0])]
    );
}

#[test]
fn the_tracker_falls_back_to_the_last_accepted_frame() {
    let good = {
        let mut c = Canvas::new(30, 20);
        c.rect([0, 0, 30, 4], GOAL_RED)
            .rect([2, 8, 8, 12], ROBOT)
            .shape([12, 10, 18, 16], RED)
            .shape([20, 10, 26, 16], BLUE);
        c
    };
    let moved = {
        let mut c = Canvas::new(30, 20);
        c.rect([0, 0, 30, 4], GOAL_RED)
            .rect([3, 8, 9, 12], ROBOT)
            .shape([12, 10, 18, 16], RED)
            .shape([20, 10, 26, 16], BLUE);
        c
    };
    let no_agent = {
        let mut c = Canvas::new(30, 20);
        c.rect([0, 0, 30, 4], GOAL_RED).shape([12, 10, 18, 16], RED).shape([20, 10, 26, 16], BLUE);
        c
    };
    let merged = {
        let mut c = Canvas::new(30, 20);
        c.rect([0, 0, 30, 4], GOAL_RED).rect([2, 8, 8, 12], ROBOT).overlapping([12, 10, 18, 16], [16, 10, 22, 16], RED);
        c
    };
    let no_goal = {
        let mut c = Canvas::new(30, 20);
        c.rect([2, 8, 8, 12], ROBOT).shape([12, 10, 18, 16], RED).shape([20, 10, 26, 16], BLUE);
        c
    };

    let mut t = TrackingDetector::default();
    let first = t.detect(&no_agent.px, 20, 30).expect("detect");
    assert_eq!(first.status, FrameStatus::NoHistory(DetectionFailure::NoAgent));
    assert_eq!(first.boxes.len(), 3, "its own partial detection");
    let a = t.detect(&good.px, 20, 30).expect("detect");
    assert_eq!(a.status, FrameStatus::Detected);
    for (frame, why) in [
        (&no_agent, DetectionFailure::NoAgent),
        (&merged, DetectionFailure::DebrisCount { expected: 2, found: 1 }),
        (&no_goal, DetectionFailure::NoGoal),
    ] {
        let out = t.detect(&frame.px, 20, 30).expect("detect");
        assert_eq!(out.status, FrameStatus::FellBack(why));
        assert_eq!(out.boxes, a.boxes, "the last accepted frame's boxes");
    }
    let b = t.detect(&moved.px, 20, 30).expect("detect");
    assert_eq!(b.status, FrameStatus::Detected);
    assert_ne!(b.boxes, a.boxes);
    let s = t.stats();
    assert_eq!((s.frames, s.detected, s.fell_back, s.no_history), (6, 2, 3, 1));

    // With the count known, a frame with more debris fails too.
    let mut t = TrackingDetector::default().with_expected_debris(1);
    assert_eq!(
        t.detect(&good.px, 20, 30).expect("detect").status,
        FrameStatus::NoHistory(DetectionFailure::DebrisCount { expected: 1, found: 2 })
    );

    // A whole video at once, as read_video stores it.
    let video: Vec<u8> = [&good, &merged, &moved].iter().flat_map(|c| c.px.iter().copied()).collect();
    let mut t = TrackingDetector::default();
    let out = t.detect_video(&video, 20, 30).expect("video");
    let st: Vec<_> = out.iter().map(|o| o.status).collect();
    assert_eq!(
        st,
        vec![
            FrameStatus::Detected,
            FrameStatus::FellBack(DetectionFailure::DebrisCount { expected: 2, found: 1 }),
            FrameStatus::Detected
        ]
    );
    assert_eq!(t.stats().fell_back, 1);
}

#[test]
fn any_bytes_give_boxes_inside_the_frame_and_never_panic() {
    let det = PixelDetector::default();
    let mut rng = SeededRng::seed(3);
    let palette = [FLOOR, ROBOT, PUPIL, RED.0, RED.1, BLUE.0, GOAL_RED, [0, 0, 0]];
    for _ in 0..200 {
        let (h, w) = (1 + rng.below(23), 1 + rng.below(23));
        let px: Vec<u8> = if rng.below(2) == 1 {
            (0..h * w * 3).map(|_| rng.below(256) as u8).collect()
        } else {
            (0..h * w).flat_map(|_| palette[rng.below(palette.len())]).collect()
        };
        for b in det.detect(&px, h, w).expect("detect") {
            let [x0, y0, x1, y1] = b.bbox_xyxy_px;
            assert!(0.0 <= x0 && x0 < x1 && x1 <= w as f32 && 0.0 <= y0 && y0 < y1 && y1 <= h as f32, "{b:?}");
        }
    }
}
