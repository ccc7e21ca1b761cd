affordances_sha256: cc4cd77588c2cd3c1409e214ede13b3408ec29c3db68e47e1391a4ee890eb6d3
algo: a2c
dataset: /root/.cache/affnav_sb3/small
deterministic_eval: false
env: AffNav/AffordanceNav-v0
env_kwargs:
  dataset: /root/.cache/affnav_sb3/small
eval_env_kwargs:
  dataset: /root/.cache/affnav_sb3/small
eval_episodes: 200
extractor: omg
extractor_config:
  class: OMGExtractor
  kwargs:
    classifier:
      choice: auto
      path: /root/.cache/affnav_sb3/small/manipulation_classifier.pt
      sha256: c0628baaea5dc8e423f7ecaced955c645f6983231cdd97258ed629ac8d619688
    encoder:
      choice: auto
      path: /root/.cache/affnav_sb3/small/visual_encoder.pt
      sha256: 9a927cab359f6bb2fe47c05cf66cbdfb4ab32a3dfdd18cf923ad5f74691f5cf3
    gcn_preset: cpu
    graph_sha256: 7359ea3b6ba96d239d5b18ba33449927a733a8b630dc4ec999b99a8f2b728f09
    rgb_branch: encoder
    use_affordance: true
    use_graph: true
    word_vectors: shipped MiniLM table
features: table
git_commit: 3aca6d3f4939e432d5cd440e9cfd485f5954ee3b
graph_sha256: edc9d9da593f05492780ba309b089b51f2c246bcfef0f1fd4c995b98f80b56e8
hyperparams:
  ent_coef: 0.01
  gae_lambda: 1.0
  gamma: 0.99
  learning_rate: 0.0001
  max_grad_norm: 0.5
  n_steps: 20
  vf_coef: 0.5
manifest_sha256: 016d0e185883cc7613c698aad9bbd3aa9029dbd68a27d7aeee5fa34238fa28ad
n_envs: 12
n_timesteps: 1000000
package_version: 0.1.0
seed: 0
