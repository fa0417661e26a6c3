//! Rendering: pixel-exact golden frames, and ground-truth boxes checked against the pixels.
//!
//! Goldens live in `tests/golden/`; after an intended change to the look, regenerate them with
//! `VIRL_BLESS_GOLDEN=1 cargo test -p virl-envs --test frames` and look at every PNG.

use std::path::PathBuf;
use virl_envs::{colour_of_debris, Embodiment, EnvConfig, Layout, ObjectClass, SweepToGoalEnv, Variant};

const ALL: [Embodiment; 4] =
    [Embodiment::Gripper, Embodiment::ShortStick, Embodiment::MediumStick, Embodiment::LongStick];

fn golden_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/golden").join(name)
}

fn read_png(path: &PathBuf) -> (u32, Vec<u8>) {
    let file =
        std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}; bless with VIRL_BLESS_GOLDEN=1", path.display()));
    let mut dec = png::Decoder::new(std::io::BufReader::new(file)).read_info().expect("png header");
    let mut buf = vec![0; dec.output_buffer_size().expect("size")];
    let info = dec.next_frame(&mut buf).expect("png frame");
    assert_eq!(info.color_type, png::ColorType::Rgb, "{}: golden must be RGB", path.display());
    buf.truncate(info.buffer_size());
    (info.width, buf)
}

fn write_png(path: &PathBuf, size: u32, rgb: &[u8]) {
    let file = std::fs::File::create(path).expect("create golden");
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), size, size);
    enc.set_color(png::ColorType::Rgb);
    enc.write_header().expect("header").write_image_data(rgb).expect("write");
}

#[test]
fn initial_frames_match_goldens_pixel_for_pixel() {
    let bless = std::env::var_os("VIRL_BLESS_GOLDEN").is_some();
    for e in ALL {
        for size in [112u32, 384] {
            let cfg = EnvConfig { layout: Layout::Fixed, ..EnvConfig::new(e, 3) };
            let mut env = SweepToGoalEnv::new(cfg).expect("env");
            let frame = env.render(size).expect("render");
            let path = golden_path(&format!("{e}_initial_{size}.png"));
            if bless {
                write_png(&path, size, &frame);
                continue;
            }
            let (w, golden) = read_png(&path);
            assert_eq!(w, size);
            let diff = frame.chunks(3).zip(golden.chunks(3)).filter(|(a, b)| a != b).count();
            assert_eq!(diff, 0, "{e} at {size}px: {diff} pixels differ from {}", path.display());
        }
    }
}

/// Independent of the box code: finds every pixel of each debris' fill or outline colour in the
/// frame and compares their extent with the reported box (within 1.5 px, the rasteriser's
/// rounding).
/// Debris whose box comes within 4 px of another debris' box or of the goal zone are skipped
/// (their pixels would mix with the neighbour's or the tinted zone's); returns the ids checked.
fn assert_debris_boxes_match_pixels(env: &mut SweepToGoalEnv, size: u32, tag: &str) -> Vec<u32> {
    let frame = env.render(size).expect("render");
    let boxes = env.object_boxes(size);
    assert_eq!(boxes.len(), env.spec().num_debris + 2);
    assert_eq!(boxes[0].class, ObjectClass::Agent);
    assert_eq!(boxes[boxes.len() - 1].class, ObjectClass::Goal);
    let debris: Vec<_> = boxes.iter().filter(|b| b.class == ObjectClass::Debris).collect();
    let near =
        |a: [f32; 4], b: [f32; 4]| a[0] - 4.0 < b[2] && b[0] - 4.0 < a[2] && a[1] - 4.0 < b[3] && b[1] - 4.0 < a[3];
    let mut checked = vec![];
    let goal = boxes[boxes.len() - 1].bbox_xyxy_px;
    let alone = |b: &&&virl_envs::ObjectBox| {
        !near(b.bbox_xyxy_px, goal) && debris.iter().all(|o| o.id == b.id || !near(b.bbox_xyxy_px, o.bbox_xyxy_px))
    };
    for b in debris.iter().filter(alone) {
        checked.push(b.id);
        let (fill, outline) = colour_of_debris(b.colour.expect("debris colour"));
        let mut lo = [f32::INFINITY; 2];
        let mut hi = [f32::NEG_INFINITY; 2];
        // Only this debris: pixels inside its box grown by 3 px (debris of one colour may be near).
        let g = 3.0;
        for y in 0..size {
            for x in 0..size {
                let (fx, fy) = (x as f32 + 0.5, y as f32 + 0.5);
                let bb = b.bbox_xyxy_px;
                if fx < bb[0] - g || fx > bb[2] + g || fy < bb[1] - g || fy > bb[3] + g {
                    continue;
                }
                let i = ((y * size + x) * 3) as usize;
                let px = [frame[i], frame[i + 1], frame[i + 2]];
                if px == fill || px == outline {
                    lo = [lo[0].min(x as f32), lo[1].min(y as f32)];
                    hi = [hi[0].max(x as f32 + 1.0), hi[1].max(y as f32 + 1.0)];
                }
            }
        }
        let found = [lo[0], lo[1], hi[0], hi[1]];
        for k in 0..4 {
            assert!(
                (found[k] - b.bbox_xyxy_px[k]).abs() <= 1.5,
                "{tag} debris {}: pixels {found:?}, box {:?}",
                b.id,
                b.bbox_xyxy_px
            );
        }
    }
    checked
}

#[test]
fn debris_boxes_are_tight_around_their_pixels() {
    for seed in 0..4u64 {
        let cfg = EnvConfig { variant: Variant::Colour, ..EnvConfig::new(Embodiment::ShortStick, 4) };
        let mut env = SweepToGoalEnv::new(cfg).expect("env");
        env.reset(Some(seed));
        for _ in 0..6 {
            env.step(&[0.7, 0.2]).expect("step");
        }
        assert_debris_boxes_match_pixels(&mut env, 224, &format!("seed {seed}"));
    }
}

#[test]
fn rotated_star_and_shape_boxes_are_tight_around_their_pixels() {
    // Stars are compound colliders (a core and five points): their box once came from the
    // compound's rotated local box, up to 40% too wide. The expert's pushing turns the debris.
    let mut turned_checked = 0;
    for (k, variant) in [Variant::Standard, Variant::Shape].into_iter().enumerate() {
        let cfg = EnvConfig {
            variant,
            debris_shape: virl_envs::DebrisShape::Star,
            ..EnvConfig::new(Embodiment::MediumStick, 3)
        };
        let mut env = SweepToGoalEnv::new(cfg).expect("env");
        let mut expert = virl_envs::Expert::new(virl_envs::ExpertConfig { seed: k as u64, ..Default::default() });
        let mut action = vec![0.0; env.spec().action_dim];
        for seed in 0..2u64 {
            env.reset(Some(seed));
            expert.reset();
            for step in 0..60 {
                expert.act(&env, &mut action);
                env.step(&action).expect("step");
                if step % 3 == 2 {
                    let tag = format!("{variant} seed {seed} step {step}");
                    for id in assert_debris_boxes_match_pixels(&mut env, 224, &tag) {
                        let a = env.debris_pose(id as usize - 1).angle_rad;
                        // 0 for a star turned by a multiple of 72 degrees, 1 halfway between.
                        if (a * 2.5).sin().abs() > 0.5 {
                            turned_checked += 1;
                        }
                    }
                }
            }
        }
    }
    assert!(turned_checked >= 5, "too few turned debris were checked: {turned_checked}");
}

#[test]
fn boxes_scale_with_the_frame_size() {
    let env = SweepToGoalEnv::new(EnvConfig::new(Embodiment::Gripper, 3)).expect("env");
    let (a, b) = (env.object_boxes(112), env.object_boxes(384));
    for (x, y) in a.iter().zip(&b) {
        assert_eq!((x.id, x.class), (y.id, y.class));
        for k in 0..4 {
            assert!((x.bbox_xyxy_px[k] * 384.0 / 112.0 - y.bbox_xyxy_px[k]).abs() < 1e-3);
        }
    }
}

#[test]
fn incremental_rendering_equals_rendering_from_scratch() {
    // The renderer restores only what the previous frame drew over; an env that renders every
    // step must produce the same pixels as one that renders rarely, across resets that change the
    // goal colour (domain shift) and with every embodiment.
    for e in ALL {
        let cfg = EnvConfig { variant: Variant::DomainShift, max_episode_steps: Some(15), ..EnvConfig::new(e, 4) };
        let (mut every, mut rare) =
            (SweepToGoalEnv::new(cfg.clone()).expect("env"), SweepToGoalEnv::new(cfg).expect("env"));
        every.reset(Some(3));
        rare.reset(Some(3));
        let mut rng = virl_envs::EnvRng::seed(8);
        for k in 0..60 {
            let a: Vec<f32> = (0..every.spec().action_dim).map(|_| rng.uniform(-1.0, 1.0)).collect();
            for env in [&mut every, &mut rare] {
                if env.step(&a).expect("step").truncated {
                    env.reset(None);
                }
            }
            let f = every.render(96).expect("render");
            if k % 7 == 0 {
                assert!(f == rare.render(96).expect("render"), "{e} step {k}: frames differ");
            }
        }
    }
}
