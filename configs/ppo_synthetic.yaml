# PPO fine-tuning of helper-5's supervised synthetic network (checkpoints/synthetic_supervised.pt,
# its network and action_scale; `net` is only used when init_policy is empty) on helper-3's synthetic
# scenarios (poses and BEV maps known). From scratch (the "ppo" row of bench/pg_compare.py):
#   python -m learners.ppo --config configs/ppo_synthetic.yaml --set init_policy= lr=0.0003 \
#     init_std=0.2 iterations=60 out_dir=runs/ppo_synthetic checkpoint=
# Train: 4 sequences of seed 0; held-out (iteration choice): 4 sequences of seed 1;
# reported: 4 test sequences of seed 1000 (constant / oracle / learned in bench/pg_compare.py).
algorithm: ppo
data:
  source: synthetic
  synth_seed: 0
  synth_sequences: 4
  synth_val_sequences: 4
  synth_test_seed: 1000
  synth_test_sequences: 4
  synth_frames: 150
net:
  num_cavs: 2
  use_positional: true
  use_extra: true
  use_bev: true
  hidden: [64, 64]
  shared: false
  bev_channels: 8
  positional:
    num_frequencies: 8
init_policy: checkpoints/synthetic_supervised.pt
preset: dmstrack
action_scale: 2.0
window: 10
gate: 2.0
num_envs: 16
frames_per_env: 10
iterations: 30
init_std: 0.05
distribution: tanh_normal
value_hidden: [64, 64]
time_scale: 10.0
gamma: 0.95
lmbda: 0.95
lr: 0.00003
value_lr: 0.001
epochs: 4
minibatch: 40
clip_epsilon: 0.2
entropy_coef: 0.0
critic_coef: 1.0
grad_clip: 1.0
eval_every: 10
protocol: reference
seed: 0
out_dir: runs/ppo_synthetic_from_supervised
checkpoint: checkpoints/synthetic_ppo.pt
threads: 1
