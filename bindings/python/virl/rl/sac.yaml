# SAC on VIRL Sweep-to-Goal (virl.rl.config, OmegaConf). `base` holds every key; a preset
# overrides some of them; the command line overrides both (`--total-steps`, ..., or any key as a
# trailing `key.sub=value`). The benchmark's budgets pick a preset and override keys the same way.
base:
  preset: null               # set to the preset's name when a config is loaded
  seed: 0
  threads: 1                 # torch.set_num_threads
  device: cpu                # torch device of the networks, replay buffer and updates (cuda, cuda:1, mps);
                             # the simulator and a learned reward run in Rust on the CPU
  env:
    id: VIRL-SweepToGoal-1debris
    embodiment: gripper
    reward: env              # env (the env's own, dense), sparse, learned (any method's encoder
                             # folder) or virl (a VIRL encoder: builtin:<embodiment> or a folder)
    encoder: null            # with reward learned / virl: the encoder
    frame_stack: 3           # XIRL stacks 3 state vectors
    reward_scale: 1.0        # the learner's reward: reward * reward_scale + reward_loc (training env
    reward_loc: 0.0          # only; eval returns are the env's). The env never terminates, so a shift
                             # leaves the optimal policy unchanged.
    action_range: full       # the actor's bounds: full ([-1, 1]) or unsaturated (utils.UNSATURATED_RANGE)
    sort_debris: false       # the learner's state with its debris slots ordered by distance to the
                             # goal, farthest first (virl.rl.sort_debris)
    kwargs: {}               # any other gym.make_vec keyword (layout, variant, ...)
  collector:
    total_steps: 500000
    init_random_steps: 5000  # uniform random actions before learning starts
    num_envs: 1              # native vector env, stepped together
    steps_per_batch: 1       # env steps per env between update rounds
  replay_buffer:
    size: 1000000
  network:
    hidden_sizes: [1024, 1024]
    activation: relu
    log_std_min: -5.0
    log_std_max: 2.0
    critic_hidden_sizes: null  # null: hidden_sizes
    critic_norm: null        # null, layer_norm (DroQ-style) or batch_renorm (CrossQ)
    critic_dropout: null     # dropout in the critics' hidden layers (DroQ: 0.01)
    batch_renorm_warmup: 10000  # updates before BatchRenorm uses its running statistics
  optim:
    loss: sac                # sac (SACLoss + target critics) or crossq (CrossQLoss, no targets)
    n_steps: 1               # n-step returns (TorchRL's MultiStepTransform)
    batch_size: 1024
    utd_ratio: 1.0           # gradient updates per env step
    lr_actor: 1.0e-4
    lr_critic: 1.0e-4
    lr_alpha: 1.0e-4
    adam_eps: 1.0e-8
    gamma: 0.99
    tau: 0.005
    target_update_period: 2  # soft target update every this many updates
    alpha_init: 0.1          # learned
    target_entropy: auto     # auto: -|A| (shifted for narrower actor bounds, see utils.target_entropy)
    policy_delay: 1          # actor and temperature step every this many critic updates
    adam_beta1: 0.9
    loss_function: l2
    deactivate_vmap: false   # SACLoss: loop over the twin critics instead of torch.vmap
    compile: false           # torch.compile the update (loss, backward, optimiser steps; virl.rl.update):
                             # equal to eager to float rounding, not bitwise; needs a C++ compiler
  eval:
    every: 5000              # env steps
    episodes: 50             # deterministic (policy mean), one batched rollout
    seed_offset: 1000000     # eval layouts: seeds seed + offset + i, the same at every eval
    threshold: 0.8           # results.json reports the first eval reaching it
  checkpoint:
    every: 25000             # env steps; atomic write of OUT/checkpoint.pt
    replay_buffer: true      # include the replay buffer (resume continues with it)
  logger:
    tensorboard: true        # if the tensorboard package is installed
    progress: true           # tqdm if installed, else a line every 10%

presets:
  # XIRL's SAC for X-MAGICAL (google-research/xirl, configs/rl): gripper 500k steps.
  paper: {}

  # Sized for 2 CPU cores and 3 debris, env (dense) reward: small MLPs and batches, a higher lr,
  # 3-step returns, one update per env step, the debris slots of the learner's state sorted by
  # distance to the goal (env.sort_debris), and the learner's reward shifted by +0.8 (the env
  # never terminates, so the shift leaves the optimal policy unchanged; it starts the critics near
  # their fixed point instead of 60-80 below it). Measured (seed 0, 200k steps, about 42 min):
  # medium stick 0.79, gripper 0.62, short stick 0.63 (the previous preset: 0.51 at 200k, 0.11
  # and 0.13 at 30k; unsorted, the gripper 0.27 at 200k);
  # the long stick needs 30k steps (1.0). Seed 1: medium 0.69, short 0.41; long stick seed 2's
  # critics diverge (0.22 at 30k), which network.critic_norm=layer_norm prevents (1.00 / 1.00 /
  # 0.99 on seeds 0-2). With LayerNorm critics (this preset), 200k steps, seeds 0-2: medium stick
  # 0.80 / 0.79 / 0.99, gripper 0.83 / 0.60 / 0.96, short stick 0.51 / 0.59 / 0.31.
  # Why each setting differs from `paper`: examples/sac/README.md.
  cpu:
    env:
      id: VIRL-SweepToGoal-3debris
      reward_loc: 0.8
      sort_debris: true
    collector:
      total_steps: 200000
      init_random_steps: 2000
      num_envs: 4
      steps_per_batch: 4
    replay_buffer:
      size: 100000           # the last 100k steps
    network:
      hidden_sizes: [128, 128]
      critic_norm: layer_norm  # LayerNorm in the critics' hidden layers: no critic divergence
    optim:
      n_steps: 3
      batch_size: 128
      utd_ratio: 1.0
      lr_actor: 1.0e-3
      lr_critic: 1.0e-3
      lr_alpha: 1.0e-3
      tau: 0.01
      target_update_period: 1
    eval:
      every: 10000
      episodes: 50
    checkpoint:
      every: 10000
