//! VIRL's encoder and its pretraining objective on synthetic pushing videos.

mod common;

use candle_core::{DType, Device};
use candle_nn::{Optimizer, VarBuilder};
use virl::{
    Checkpoint, Encoded, FrameRef, GraphBatch, MethodConfig, MissedDetections, Model, Objective, Preset, SampledClips,
    VirlConfig, VirlError, VirlModel,
};
use virl_rng::SeededRng;

fn tiny_with(cfg: VirlConfig) -> (Checkpoint, VirlModel) {
    let ckpt = Checkpoint::init(&MethodConfig::Virl(cfg.clone()), &Device::Cpu).unwrap();
    let model = VirlModel::new(&cfg, VarBuilder::from_varmap(&ckpt.varmap, DType::F32, &Device::Cpu)).unwrap();
    (ckpt, model)
}

fn tiny() -> (Checkpoint, VirlModel) {
    tiny_with(VirlConfig::preset(Preset::Tiny))
}

fn to_vec(t: &candle_core::Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

#[test]
fn graphs_with_different_object_counts_embed_independently_of_their_batch() {
    let (_ckpt, model) = tiny();
    let model = model.encoder();
    let one = common::graphs(32, &[0.3], 1); // 3 objects
    let three = common::graphs(32, &[0.6], 3); // 5 objects
    let alone = model.forward(&GraphBatch::new(&one, &Device::Cpu).unwrap()).unwrap();
    assert_eq!(alone.dims(), &[1, 8]);
    let both = GraphBatch::new(&[one, three].concat(), &Device::Cpu).unwrap();
    assert_eq!(both.num_nodes, vec![3, 5]);
    let together = model.forward(&both).unwrap();
    assert_eq!(together.dims(), &[2, 8]);
    let (a, b) = (to_vec(&alone), to_vec(&together.get(0).unwrap()));
    for (x, y) in a.iter().zip(&b) {
        assert!((x - y).abs() < 1e-5, "{a:?} vs {b:?}");
    }
}

#[test]
fn frames_of_the_wrong_size_are_rejected() {
    let (_ckpt, model) = tiny();
    let g = GraphBatch::new(&common::graphs(16, &[0.0], 1), &Device::Cpu).unwrap();
    assert!(matches!(model.encoder().forward(&g), Err(VirlError::InvalidInput(_))));
    let (f, b) = common::scene(16, 0.0, 1);
    let frames = [FrameRef { rgb_hw3: &f, boxes: &b }];
    assert!(matches!(model.embed(&frames, &mut MissedDetections::none()), Err(VirlError::InvalidInput(_))));
}

/// A frame and its boxes.
type Scene = (Vec<u8>, Vec<virl::ObjectBox>);

/// 3 videos of different lengths, 4 sampled frames each, debris counts 1, 2, 1: the scenes and
/// their clips.
fn batch() -> (Vec<Scene>, SampledClips) {
    // 3 videos of different lengths, 4 sampled frames each, debris counts 1, 2, 1
    let lens = [10usize, 14, 8];
    let steps: Vec<Vec<usize>> = vec![vec![0, 3, 6, 9], vec![1, 5, 9, 13], vec![0, 2, 5, 7]];
    let scenes = steps
        .iter()
        .zip(lens)
        .zip([1usize, 2, 1])
        .flat_map(|((s, len), debris)| s.iter().map(move |&k| common::scene(32, k as f32 / (len - 1) as f32, debris)))
        .collect();
    (scenes, SampledClips { steps, seq_lens: lens.to_vec() })
}

fn refs(scenes: &[Scene]) -> Vec<FrameRef<'_>> {
    scenes.iter().map(|(f, b)| FrameRef { rgb_hw3: f, boxes: b }).collect()
}

fn loss_of(model: &VirlModel, objective: &Objective) -> virl::LossTerms {
    let (scenes, clips) = batch();
    let encoded: Encoded = model.encode(&refs(&scenes), &mut MissedDetections::none()).unwrap();
    objective.loss(&encoded, &clips, &mut SeededRng::seed(0)).unwrap()
}

#[test]
fn the_loss_is_tcc_plus_weighted_reconstruction_and_reaches_every_part() {
    let mut cfg = VirlConfig::preset(Preset::Tiny);
    cfg.objective.reconstruction_weight = 0.25;
    let (ckpt, model) = tiny_with(cfg.clone());
    let objective = Objective::new(&cfg.objective).unwrap();
    assert_eq!(objective.term_names(), vec!["tcc", "rec"]);
    let loss = loss_of(&model, &objective);
    let term = |k: usize| loss.terms[k].1.to_scalar::<f32>().unwrap();
    let (total, tcc, rec) = (loss.total.to_scalar::<f32>().unwrap(), term(0), term(1));
    assert!((total - (tcc + 0.25 * rec)).abs() < 1e-6, "{total} vs {tcc} + 0.25 * {rec}");
    assert!(tcc > 0.0 && rec > 0.0);
    let grads = loss.total.backward().unwrap();
    let data = ckpt.varmap.data().lock().unwrap();
    for name in [
        "encoder.resnet.conv1.weight",
        "encoder.resnet.layer4.0.conv2.weight",
        "encoder.graph.layers.0.lin_edge.weight",
        "encoder.graph.layers.0.lin_query.weight",
        "encoder.graph.head.weight",
        "decoder.fc.weight",
        "decoder.out.weight",
    ] {
        let g = grads.get(&data[name]).unwrap_or_else(|| panic!("no gradient for {name}"));
        let norm = g.abs().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap();
        assert!(norm > 0.0, "zero gradient for {name}");
    }
    for name in ["encoder.resnet.bn1.running_mean", "encoder.resnet.layer1.0.bn1.running_var"] {
        assert!(grads.get(&data[name]).is_none(), "{name} must stay frozen");
    }
}

#[test]
fn a_few_adam_steps_lower_the_pretraining_loss() {
    let (ckpt, model) = tiny();
    let objective = Objective::new(&VirlConfig::preset(Preset::Tiny).objective).unwrap();
    let mut opt = candle_nn::AdamW::new_lr(ckpt.varmap.all_vars(), 3e-3).unwrap();
    let first = loss_of(&model, &objective).total.to_scalar::<f32>().unwrap();
    for _ in 0..15 {
        let loss = loss_of(&model, &objective);
        opt.backward_step(&loss.total).unwrap();
    }
    let last = loss_of(&model, &objective).total.to_scalar::<f32>().unwrap();
    assert!(last < first, "loss {first} -> {last}");
}

#[test]
fn inconsistent_clips_are_rejected() {
    let bad_len = SampledClips { steps: vec![vec![0, 1], vec![0, 9]], seq_lens: vec![5, 5] };
    assert!(matches!(bad_len.dims(), Err(VirlError::InvalidInput(_))));
    let ragged = SampledClips { steps: vec![vec![0, 1], vec![0]], seq_lens: vec![5, 5] };
    assert!(matches!(ragged.dims(), Err(VirlError::InvalidInput(_))));
    // TCC needs two videos; embeddings must match the clips
    let (_ckpt, model) = tiny();
    let objective = Objective::new(&VirlConfig::preset(Preset::Tiny).objective).unwrap();
    let scenes = [common::scene(32, 0.0, 1), common::scene(32, 0.5, 1)];
    let encoded = model.encode(&refs(&scenes), &mut MissedDetections::none()).unwrap();
    let mut rng = SeededRng::seed(0);
    let one_video = SampledClips { steps: vec![vec![0, 1]], seq_lens: vec![5] };
    assert!(matches!(objective.loss(&encoded, &one_video, &mut rng), Err(VirlError::InvalidInput(_))));
    let three = SampledClips { steps: vec![vec![0, 1], vec![0, 1], vec![2, 3]], seq_lens: vec![5, 5, 5] };
    assert!(matches!(objective.loss(&encoded, &three, &mut rng), Err(VirlError::InvalidInput(_))));
}

#[test]
fn listing_the_objects_in_another_order_gives_the_same_embedding() {
    // the whole encoder (ResNet per node, graph transformer, mean pool) is permutation invariant
    let (_ckpt, model) = tiny();
    let (frame, boxes) = common::scene(32, 0.4, 2);
    let mut reversed = boxes.clone();
    reversed.reverse();
    let frames = [FrameRef { rgb_hw3: &frame, boxes: &boxes }, FrameRef { rgb_hw3: &frame, boxes: &reversed }];
    let emb = model.embed(&frames, &mut MissedDetections::none()).unwrap();
    let (a, b) = (to_vec(&emb.get(0).unwrap()), to_vec(&emb.get(1).unwrap()));
    for (x, y) in a.iter().zip(&b) {
        assert!((x - y).abs() < 1e-5, "{a:?} vs {b:?}");
    }
}

#[test]
fn goal_reward_from_encoded_demonstrations_scores_starts_near_minus_one_and_goals_zero() {
    let (_ckpt, model) = tiny();
    let model = model.encoder();
    let dev = Device::Cpu;
    let first = model.forward(&GraphBatch::new(&common::graphs(32, &[0.0, 0.05, 0.1], 1), &dev).unwrap()).unwrap();
    let last = model.forward(&GraphBatch::new(&common::graphs(32, &[1.0, 0.95, 0.9], 1), &dev).unwrap()).unwrap();
    let reward = virl::GoalReward::fit(&first, &last, virl::RewardForm::Squared).unwrap();
    let r_first = reward.rewards(&first).unwrap();
    let mean: f32 = r_first.iter().sum::<f32>() / 3.0;
    assert!((mean + 1.0).abs() < 1e-5, "{r_first:?}");
    // the goal itself is the mean of the last embeddings: reward 0 there
    let goal = candle_core::Tensor::from_vec(reward.goal.clone(), (1, reward.goal.len()), &dev).unwrap();
    assert_eq!(reward.rewards(&goal).unwrap(), vec![0.0]);
}

#[test]
fn the_paper_preset_builds_and_embeds_a_112_px_frame_to_512_dims() {
    let (ckpt, model) = tiny_with(VirlConfig::preset(Preset::Paper));
    let (f, b) = common::scene(112, 0.5, 1);
    let encoded = model.encode(&[FrameRef { rgb_hw3: &f, boxes: &b }], &mut MissedDetections::none()).unwrap();
    assert_eq!(encoded.embeddings.dims(), &[1, 512]);
    let (recon, target) = encoded.reconstruction.unwrap();
    assert_eq!((recon.dims(), target.dims()), (&[1, 3, 28, 28][..], &[1, 3, 28, 28][..]));
    // ResNet-18 without fc: 11,176,512 parameters, plus 9,600 running statistics
    let data = ckpt.varmap.data().lock().unwrap();
    let resnet: usize =
        data.iter().filter(|(k, _)| k.starts_with("encoder.resnet.")).map(|(_, v)| v.as_tensor().elem_count()).sum();
    assert_eq!(resnet, 11_176_512 + 9_600);
}
