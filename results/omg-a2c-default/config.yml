algo: a2c
dataset: /root/.cache/affnav_sb3/small
env: AffNav/AffordanceNav-v0
env_kwargs:
  dataset: /root/.cache/affnav_sb3/small
extractor: omg
hyperparams:
  ent_coef: 0.01
  gae_lambda: 1.0
  gamma: 0.99
  learning_rate: 0.0001
  max_grad_norm: 0.5
  n_steps: 20
  vf_coef: 0.5
n_envs: 12
n_timesteps: 1000000
seed: 0
