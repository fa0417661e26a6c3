# The benchmark grid as data (virl.bench.grid, OmegaConf): the datasets, the paper's tasks and
# the budgets. `virl-bench run --config FILE` merges a file over this one and trailing
# `key=value` arguments override any key (e.g. `budgets.cpu.sac.overrides.collector.total_steps=60000`).

# Demonstration datasets (scripted experts, XIRL's folder layout), generated once and shared by
# every stage that reads them. Sizes, counts and seeds come from the budget.
datasets:
  standard:                  # the standard variant: random layouts, red squares
    variant: demo
    debris: [1, 2, 3]
    embodiments: [gripper, short_stick, medium_stick, long_stick]
  same_shape:                # Task II: 3 debris, 2 share the target shape
    variant: same_shape
    debris: [3]
    embodiments: [gripper, short_stick, medium_stick]
  domain_shift:              # Task III's test videos: new shapes and colours
    variant: domain_shift
    debris: [3]
    embodiments: [gripper, short_stick, medium_stick, long_stick]

# Every task is cross-embodiment: each embodiment in turn is held out of pretraining, and the
# reward is evaluated and used for SAC on it.
tasks:
  extrapolation-2to3:        # Task I: demos of 2 debris, SAC on 3
    train: {dataset: standard, debris: [2]}
    eval: {dataset: standard, debris: 3, variant: standard}
    env: {id: VIRL-SweepToGoal-3debris, kwargs: {}}
    embodiments: [gripper, short_stick, medium_stick, long_stick]
    missed_detection_p: [0.0]
  extrapolation-1to3:        # Task I: demos of 1 debris, SAC on 3
    train: {dataset: standard, debris: [1]}
    eval: {dataset: standard, debris: 3, variant: standard}
    env: {id: VIRL-SweepToGoal-3debris, kwargs: {}}
    embodiments: [gripper, short_stick, medium_stick, long_stick]
    missed_detection_p: [0.0]
  same-shape:                # Task II: demos and SAC on the same-shape variant (no long stick)
    train: {dataset: same_shape, debris: [3]}
    eval: {dataset: same_shape, debris: 3, variant: same_shape}
    env: {id: VIRL-SweepToGoal-3debris, kwargs: {variant: same_shape}}
    embodiments: [gripper, short_stick, medium_stick]
    missed_detection_p: [0.0]
  domain-shift:              # Task III: demos of 3 squares, SAC on new shapes and colours
    train: {dataset: standard, debris: [3]}
    eval: {dataset: domain_shift, debris: 3, variant: domain_shift}
    env: {id: VIRL-SweepToGoal-3debris, kwargs: {variant: domain_shift}}
    embodiments: [gripper, short_stick, medium_stick, long_stick]
    missed_detection_p: [0.0]
  missed-detection:          # the detection-failure ablation, on Task I 2 -> 3: each object is
    train: {dataset: standard, debris: [2]}   # dropped with probability p when the reward is computed
    eval: {dataset: standard, debris: 3, variant: standard}
    env: {id: VIRL-SweepToGoal-3debris, kwargs: {}}
    embodiments: [gripper, short_stick, medium_stick, long_stick]
    missed_detection_p: [0.1, 0.3, 0.5]

methods: [virl, virl-no-agent, xirl, tcn, lifs, graphirl, graphirl-any]

# A budget may also set `device` (default cpu: SAC's torch device and, otherwise, the Rust
# jobs' candle device: cuda, cuda:1, metal) and `gpus` (the GPU fraction each stage asks Ray for).
budgets:
  smoke:                     # a few minutes for a tiny grid: the tests
    threads: 1
    demos: {episodes: 2, valid_fraction: 0.5, size: 32, seed: 0}
    pretrain: {preset: tiny, steps: 2, eval_every: 1, checkpoint_every: 1, valid_videos: 1}
    quality: {max_videos: 2, partial_progress_layouts: 1, random_rollouts: 1, expert_rollouts: 1}
    sac:
      preset: cpu
      total_steps: {gripper: 96, short_stick: 96, medium_stick: 96, long_stick: 96}
      overrides:
        collector: {init_random_steps: 48, num_envs: 2, steps_per_batch: 4}
        eval: {every: 48, episodes: 2}
        checkpoint: {every: 48}
        network: {hidden_sizes: [16, 16]}
        optim: {batch_size: 16}
        logger: {tensorboard: false, progress: false}
    random: {episodes: 2}
    references: [env, sparse]
  cpu:                       # this 2-core machine: small encoders, the cpu SAC recipe
    threads: 1
    demos: {episodes: 10, valid_fraction: 0.2, size: 64, seed: 0}
    pretrain: {preset: small, steps: 300, eval_every: 100, checkpoint_every: 50, valid_videos: 2}
    quality: {max_videos: null, partial_progress_layouts: 20, random_rollouts: 10, expert_rollouts: 10}
    sac:
      preset: cpu
      # Where the cpu preset's env-reward reference (LayerNorm critics, 3 debris) is past 0.5 with
      # some margin, from the three-seed runs in examples/sac/results: long stick 0.89 at 5k and
      # 1.00 / 1.00 / 0.99 at 30k; medium stick, mean of seeds 0-2, 0.51 at 30k and 0.59 at 60k
      # (the bench's own three seeds: 0.59 at 60k); gripper 0.40 at 60k, 0.53 at 80k, 0.55 at 100k
      # (0.64 / 0.44 / 0.58), 0.80 at 200k, but the bench's own three seeds end at 0.48 at 100k
      # (0.44 / 0.44 / 0.55), so this budget does not judge the gripper; the short stick stays
      # below too (the bench's seeds: 0.40 at 200k), so its 200k only bounds the cost of a grid
      # that names it.
      total_steps: {gripper: 100000, short_stick: 200000, medium_stick: 60000, long_stick: 30000}
      overrides:
        eval: {every: 5000}
        logger: {tensorboard: false, progress: false}
    random: {episodes: 50}
    references: [env, sparse]
  paper:                     # the references' model presets and XIRL's SAC protocol
    threads: 1
    demos: {episodes: 100, valid_fraction: 0.1, size: 112, seed: 0}
    pretrain: {preset: paper, steps: null, eval_every: 500, checkpoint_every: 250, valid_videos: 4}
    quality: {max_videos: null, partial_progress_layouts: 50, random_rollouts: 20, expert_rollouts: 20}
    sac:
      preset: paper
      total_steps: {gripper: 500000, short_stick: 500000, medium_stick: 250000, long_stick: 75000}
      overrides:
        logger: {tensorboard: false, progress: false}
    random: {episodes: 50}
    references: [env, sparse]
