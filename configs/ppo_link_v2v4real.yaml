# PPO of an age-aware, CAV-blind covariance network over a lossy, delayed V2V link (issue 18) on
# V2V4Real: configs/ppo_v2v4real.yaml's settings (TRAIN split only, 5 train sequences held out
# for the iteration choice, the test split only reported) with the net seeing each detection's
# age and a training link of random delays: CAV 1 messages 50 ms + Exp(150 ms) late, 30 % lost.
#   python -m learners.ppo --config configs/ppo_link_v2v4real.yaml
# Reported by bench/link_learned.py --data-root ../shared/data/v2v4real (test split).
algorithm: ppo
data:
  source: v2v4real
  root: ../shared/data/v2v4real
  split: train
  cavs: ["ego", "1"]
  detector: pointpillars
  val_sequences: ["0001", "0009", "0016", "0022", "0028"]
  test_split: test
net:
  num_cavs: 2
  use_positional: true
  use_extra: true
  use_bev: false
  hidden: [256, 128]
  shared: true
  positional:
    num_frequencies: 16
  cav_blind: true
  use_age: true
init_policy: ""
preset: dmstrack
action_scale: 1.0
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
out_dir: runs/ppo_link_v2v4real
checkpoint: checkpoints/v2v4real_link_ppo.pt
threads: 1
# collector: local (in-process) or ray (TorchRL RayCollector, collector_workers remote env
# workers, the learner local; same batches as local with the same number of workers)
collector: local
collector_workers: 1
link:
  latency_ms: 50.0
  jitter_ms: 150.0
  packet_loss: 0.3
