# rl-zoo format, keyed by env id. PPO is the second learner DESIGN.md names; A2C
# (configs/a2c.yml) stays the paper's A3C stand-in. Wide batches (issue 20): 64 envs x 32 steps
# = 2,048 transitions a rollout, 4 epochs of 512-transition minibatches, so every forward and
# backward runs at a batch of 64 or more. The rest are SB3's and rl_zoo3's Atari PPO values
# (lr 2.5e-4, GAE lambda 0.95, clip 0.2, gradient norm 0.5) with the paper's gamma and entropy
# coefficient. Speed and curve on `bench`: benchmarks/README.md, "PPO at wide batches".
AffNav/AffordanceNav-v0: &affnav
  n_envs: 64
  n_timesteps: !!float 1e6
  policy: MultiInputPolicy
  learning_rate: !!float 2.5e-4
  n_steps: 32
  batch_size: 512
  n_epochs: 4
  gamma: 0.99
  gae_lambda: 0.95
  ent_coef: 0.01
  vf_coef: 0.5
  clip_range: 0.2
# The other registered ids are the same task (128-pixel frames, or frames rendered live):
# the same settings.
AffNav/AffordanceNav-128-v0: *affnav
AffNav/AffordanceNavLive-v0: *affnav
