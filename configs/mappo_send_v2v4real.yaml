# MAPPO of the sending decision (issue 32) on V2V4Real (2 CAVs: one agent, CAV 1):
# per detection a Bernoulli send decision of one shared network (trackenv/policy/send_network.py),
# a centralised critic, the team reward "count" (matched minus unmatched output boxes of the
# receiver) minus byte_price per byte (learners/mappo_send.py, docs/sending.md).
#   python -m learners.mappo_send --config configs/mappo_send_v2v4real.yaml [--ship]
# Train: the train split but the 5 held-out sequences below (the kept iteration);
# reported: the test split (bench/sending_curve.py; reads logged in docs/honesty-log.md).
data:
  source: v2v4real
  root: ../shared/data/v2v4real
  split: train
  cavs: ["ego", "1"]
  detector: pointpillars
  val_sequences: ["0001", "0009", "0016", "0022", "0028"]
  test_split: test
num_cavs: 2
send:
  byte_price: 0.0001
  byte_budget: null
  reward: count
  gap_cap: 50.0
net:
  hidden: [32, 32]
  init_logit: 0.0
window: 30
frames_per_env: 30
num_envs: 8
iterations: 16  # 40-iteration runs kept iteration 16 (held-out); cut to 16 for time
gamma: 0.9
lmbda: 0.8
value_hidden: [64, 64]
lr: 0.003
value_lr: 0.003
epochs: 4
minibatch: 40
clip_epsilon: 0.2
entropy_coef: 0.0
critic_coef: 1.0
grad_clip: 1.0
eval_every: 4
max_byte_fraction: 0.5
protocol: reference
seed: 0
out_dir: runs/mappo_send_v2v4real
checkpoint: checkpoints/v2v4real_send_mappo.pt
threads: 1
