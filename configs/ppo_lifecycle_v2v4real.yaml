# PPO of the track life cycle (issue 19) with per-track credit on V2V4Real (TRAIN split only; 5
# train sequences held out for the iteration choice; the test split only reported, each read
# logged in docs/notes/lcppo.md): per live track an output-score residual (x track_score_scale
# on the existence logit) and a terminate / confirm decision (trackenv/policy/lifecycle_network.py),
# each track credited with +p / -p for its true / false positive output this frame, the
# terminate decision with the track's own discounted count of true (+1) / false (-1) boxes.
# The tracker: configs/strict_v2v4real.yaml's (min_hits 0, checkpoints/v2v4real_existence.json);
# the policy starts as the pass-through (that tracker exactly).
# Settings: those chosen on the synthetic held-out seed (configs/ppo_lifecycle_synthetic.yaml).
#   python -m learners.ppo_lifecycle --config configs/ppo_lifecycle_v2v4real.yaml
data:
  source: v2v4real
  root: ../shared/data/v2v4real
  split: train
  cavs: ["ego", "1"]
  detector: pointpillars
  val_sequences: ["0001", "0009", "0016", "0022", "0028"]
  test_split: test
tracker:
  preset: dmstrack
  overrides:
    min_hits: 0
  existence: checkpoints/v2v4real_existence.json
net:
  hidden: [64, 64]
  init_std: 0.2
  init_logit: -4.0
  score_only: false
track_score_scale: 4.0
score_reward: log
term_reward: count
gamma: 0.99
window: 30
burn_in: 15
num_envs: 8
frames_per_env: 30
iterations: 16
value_hidden: [64, 64]
lr: 0.0003
value_lr: 0.001
epochs: 4
minibatch: 20
clip_epsilon: 0.2
entropy_coef: 0.0
critic_coef: 1.0
grad_clip: 1.0
eval_every: 2
protocol: strict
seed: 0
out_dir: runs/ppo_lifecycle_v2v4real
checkpoint: checkpoints/v2v4real_lifecycle_ppo.pt
threads: 1
collector: local
collector_workers: 1
