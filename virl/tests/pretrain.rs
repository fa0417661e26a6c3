//! The encoder and the pretraining loss on synthetic pushing videos.

mod common;

use candle_core::Device;
use candle_nn::Optimizer;
use virl::{Checkpoint, GraphBatch, PretrainBatch, VirlConfig, VirlError};

fn tiny() -> Checkpoint {
    Checkpoint::init(&VirlConfig::tiny(), &Device::Cpu).unwrap()
}

fn to_vec(t: &candle_core::Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

#[test]
fn graphs_with_different_object_counts_embed_independently_of_their_batch() {
    let ckpt = tiny();
    let model = ckpt.model().unwrap();
    let one = common::graphs(32, &[0.3], 1); // 3 objects
    let three = common::graphs(32, &[0.6], 3); // 5 objects
    let alone = model.embed(&GraphBatch::new(&one, &Device::Cpu).unwrap()).unwrap();
    assert_eq!(alone.dims(), &[1, 8]);
    let both = GraphBatch::new(&[one, three].concat(), &Device::Cpu).unwrap();
    assert_eq!(both.num_nodes, vec![3, 5]);
    let together = model.embed(&both).unwrap();
    assert_eq!(together.dims(), &[2, 8]);
    let (a, b) = (to_vec(&alone), to_vec(&together.get(0).unwrap()));
    for (x, y) in a.iter().zip(&b) {
        assert!((x - y).abs() < 1e-5, "{a:?} vs {b:?}");
    }
}

#[test]
fn frames_of_the_wrong_size_are_rejected() {
    let model = tiny().model().unwrap();
    let g = GraphBatch::new(&common::graphs(16, &[0.0], 1), &Device::Cpu).unwrap();
    assert!(matches!(model.embed(&g), Err(VirlError::InvalidInput(_))));
}

fn batch() -> PretrainBatch {
    // 3 videos of different lengths, 4 sampled frames each, debris counts 1, 2, 1
    let lens = [10usize, 14, 8];
    let steps: Vec<Vec<usize>> = vec![vec![0, 3, 6, 9], vec![1, 5, 9, 13], vec![0, 2, 5, 7]];
    let frames: Vec<_> = steps
        .iter()
        .zip(lens)
        .zip([1usize, 2, 1])
        .map(|((s, len), debris)| {
            let phases: Vec<f32> = s.iter().map(|&k| k as f32 / (len - 1) as f32).collect();
            common::graphs(32, &phases, debris)
        })
        .collect();
    PretrainBatch::new(&frames, &steps, &lens, &Device::Cpu).unwrap()
}

#[test]
fn the_loss_is_tcc_plus_weighted_reconstruction_and_reaches_every_part() {
    let mut cfg = VirlConfig::tiny();
    cfg.lambda_rec = 0.25;
    let ckpt = Checkpoint::init(&cfg, &Device::Cpu).unwrap();
    let loss = ckpt.model().unwrap().pretrain_loss(&batch()).unwrap();
    let (total, tcc, rec) = (
        loss.total.to_scalar::<f32>().unwrap(),
        loss.tcc.to_scalar::<f32>().unwrap(),
        loss.rec.to_scalar::<f32>().unwrap(),
    );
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
    let ckpt = tiny();
    let model = ckpt.model().unwrap();
    let batch = batch();
    let mut opt = candle_nn::AdamW::new_lr(ckpt.varmap.all_vars(), 3e-3).unwrap();
    let first = model.pretrain_loss(&batch).unwrap().total.to_scalar::<f32>().unwrap();
    for _ in 0..15 {
        let loss = model.pretrain_loss(&batch).unwrap();
        opt.backward_step(&loss.total).unwrap();
    }
    let last = model.pretrain_loss(&batch).unwrap().total.to_scalar::<f32>().unwrap();
    assert!(last < first, "loss {first} -> {last}");
}

#[test]
fn inconsistent_pretrain_batches_are_rejected() {
    let g = common::graphs(32, &[0.0, 0.5], 1);
    let dev = Device::Cpu;
    let bad_len = PretrainBatch::new(&[g.clone(), g.clone()], &[vec![0, 1], vec![0, 9]], &[5, 5], &dev);
    assert!(matches!(bad_len, Err(VirlError::InvalidInput(_))));
    let ragged = PretrainBatch::new(&[g.clone(), g[..1].to_vec()], &[vec![0, 1], vec![0]], &[5, 5], &dev);
    assert!(matches!(ragged, Err(VirlError::InvalidInput(_))));
    let one_video = PretrainBatch::new(&[g], &[vec![0, 1]], &[5], &dev).unwrap();
    let model = tiny().model().unwrap();
    assert!(matches!(model.pretrain_loss(&one_video), Err(VirlError::InvalidInput(_))));
}

#[test]
fn listing_the_objects_in_another_order_gives_the_same_embedding() {
    // the whole encoder (ResNet per node, graph transformer, mean pool) is permutation invariant
    let model = tiny().model().unwrap();
    let (frame, boxes) = common::scene(32, 0.4, 2);
    let mut reversed = boxes.clone();
    reversed.reverse();
    let mut g = virl::Graphify::new(0.0, 0).unwrap();
    let graphs = vec![g.frame(&frame, 32, 32, &boxes).unwrap(), g.frame(&frame, 32, 32, &reversed).unwrap()];
    let emb = model.embed(&GraphBatch::new(&graphs, &Device::Cpu).unwrap()).unwrap();
    let (a, b) = (to_vec(&emb.get(0).unwrap()), to_vec(&emb.get(1).unwrap()));
    for (x, y) in a.iter().zip(&b) {
        assert!((x - y).abs() < 1e-5, "{a:?} vs {b:?}");
    }
}

#[test]
fn goal_reward_from_encoded_demonstrations_scores_starts_near_minus_one_and_goals_zero() {
    let model = tiny().model().unwrap();
    let dev = Device::Cpu;
    let first = GraphBatch::new(&common::graphs(32, &[0.0, 0.05, 0.1], 1), &dev).unwrap();
    let last = GraphBatch::new(&common::graphs(32, &[1.0, 0.95, 0.9], 1), &dev).unwrap();
    let reward = model.goal_reward(&first, &last, virl::RewardForm::Squared).unwrap();
    let r_first = reward.rewards(&model.embed(&first).unwrap()).unwrap();
    let mean: f32 = r_first.iter().sum::<f32>() / 3.0;
    assert!((mean + 1.0).abs() < 1e-5, "{r_first:?}");
    // the goal itself is the mean of the last embeddings: reward 0 there
    let goal = candle_core::Tensor::from_vec(reward.goal.clone(), (1, reward.goal.len()), &dev).unwrap();
    assert_eq!(reward.rewards(&goal).unwrap(), vec![0.0]);
}

#[test]
fn the_paper_preset_builds_and_embeds_a_112_px_frame_to_512_dims() {
    let cfg = VirlConfig::paper();
    let ckpt = Checkpoint::init(&cfg, &Device::Cpu).unwrap();
    let model = ckpt.model().unwrap();
    let graphs = GraphBatch::new(&common::graphs(112, &[0.5], 1), &Device::Cpu).unwrap();
    let emb = model.embed(&graphs).unwrap();
    assert_eq!(emb.dims(), &[1, 512]);
    let recon = model.decoder().forward(&emb).unwrap();
    assert_eq!(recon.dims(), &[1, 3, 28, 28]);
    // ResNet-18 without fc: 11,176,512 parameters, plus 9,600 running statistics
    let data = ckpt.varmap.data().lock().unwrap();
    let resnet: usize =
        data.iter().filter(|(k, _)| k.starts_with("encoder.resnet.")).map(|(_, v)| v.as_tensor().elem_count()).sum();
    assert_eq!(resnet, 11_176_512 + 9_600);
}
