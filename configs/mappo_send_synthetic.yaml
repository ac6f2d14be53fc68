# MAPPO of the sending decision (issue 32) on synthetic scenes with 4 CAVs (3 agents):
# per detection a Bernoulli send decision of one shared network (trackenv/policy/send_network.py),
# a centralised critic, the team reward "count" (matched minus unmatched output boxes of the
# receiver) minus byte_price per byte (learners/mappo_send.py, docs/sending.md).
#   python -m learners.mappo_send --config configs/mappo_send_synthetic.yaml [--ship]
# Train: 4 sequences of seed 0; held-out (the kept iteration): 4 sequences of seed 1;
# reported: test seed 1000 (bench/sending_curve.py).
data:
  source: synthetic
  synth_seed: 0
  synth_sequences: 4
  synth_val_sequences: 4
  synth_test_seed: 1000
  synth_test_sequences: 4
  synth_frames: 150
num_cavs: 4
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
iterations: 16  # 40-iteration runs kept iteration 8 (held-out); cut to 16 for time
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
out_dir: runs/mappo_send_synthetic
checkpoint: checkpoints/synthetic_send_mappo.pt
threads: 1
