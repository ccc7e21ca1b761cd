AffNav/AffordanceNav-v0:
  n_envs: 12
  n_timesteps: !!float 2e5
  policy: MultiInputPolicy
  learning_rate: !!float 2.5e-4
  n_steps: 128
  batch_size: 256
  n_epochs: 4
  gamma: 0.99
  gae_lambda: 0.95
  ent_coef: 0.01
  vf_coef: 0.5
  clip_range: 0.2
