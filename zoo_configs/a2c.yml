# rl-zoo format, keyed by env id. A2C stands in for the paper's A3C; the values follow the paper
# and SAVN: Adam lr 1e-4, gamma 0.99, GAE lambda 1.0, entropy 0.01, value coefficient 0.5, and
# 12 parallel envs (the paper's 12 agents). The OMG extractor is added by affnav_sb3.train (or by
# a2c_omg.py for rl_zoo3), because a YAML policy_kwargs string cannot name a custom class.
AffNav/AffordanceNav-v0: &affnav
  n_envs: 12
  # The cpu budget: 1M steps (the paper trains far longer; see README for the measured time).
  n_timesteps: !!float 1e6
  policy: MultiInputPolicy
  learning_rate: !!float 1e-4
  n_steps: 20
  gamma: 0.99
  gae_lambda: 1.0
  ent_coef: 0.01
  vf_coef: 0.5
  # SAVN's A3C clips the gradient norm at 100 (runners/a3c_train.py:
  # clip_grad_norm_(..., 100.0)); SB3's default of 0.5 clipped OMG from its first update
  # (norm 0.69 at initialisation) but not BASELINE (0.22). SAVN sums its loss over the rollout
  # where SB3 averages it, so 100 never binds here either: in effect, no clipping, as in SAVN.
  max_grad_norm: 100.0
  policy_kwargs: "dict(optimizer_class=th.optim.Adam, optimizer_kwargs=dict(eps=1e-5))"
# The other registered ids are the same task (128-pixel frames, or frames rendered live):
# the same settings.
AffNav/AffordanceNav-128-v0: *affnav
AffNav/AffordanceNavLive-v0: *affnav
