# PPO from the constant covariance (a fresh network: its output layer starts at zero) with
# per-detection credit (learners/advantages.py: each detection's action is credited with the
# error of the track it updated) on the synthetic scenarios (poses and BEV maps known).
#   python -m learners.ppo --config configs/ppo_synthetic.yaml
# Train: 4 sequences of seed 0; held-out (iteration choice): 4 sequences of seed 1;
# reported: 4 test sequences of seed 1000 (constant / oracle / learned in bench/pg_compare.py).
# Frame credit (one scalar reward per frame, GAE): --set credit=frame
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
init_policy: ""
preset: dmstrack
action_scale: 2.0
window: 10
gate: 2.0
num_envs: 16
frames_per_env: 10
iterations: 60
init_std: 0.3
distribution: tanh_normal
value_hidden: [64, 64]
time_scale: 10.0
credit: detection
gamma: 0.95
lmbda: 0.95
lr: 0.0003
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
out_dir: runs/ppo_synthetic
checkpoint: checkpoints/synthetic_ppo.pt
threads: 1
# collector: local (in-process) or ray (TorchRL RayCollector, collector_workers remote env
# workers, the learner local; same batches as local with the same number of workers)
collector: local
collector_workers: 1
