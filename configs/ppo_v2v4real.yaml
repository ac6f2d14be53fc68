# PPO fine-tuning of the supervised covariance network on V2V4Real (TRAIN split only: 5 train
# sequences held out for choosing the iteration; the test split is only reported).
# init_policy: helper-5's supervised policy file (its network and action_scale are used; `net`
# below is only the fallback when init_policy is empty). Small lr and exploration noise.
# The shipped checkpoints/v2v4real_ppo.pt came from `--init-policy runs/s3/best_policy.pt`
# (helper-5's action_scale 3.0 run, epoch 2 by validation recall; not committed): held-out AMOTA
# 0.3958 at iteration 30, vs 0.3955 (iteration 0) when fine-tuning checkpoints/v2v4real_supervised.pt.
algorithm: ppo
data:
  source: v2v4real
  root: /work/shared/data/v2v4real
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
init_policy: checkpoints/v2v4real_supervised.pt
preset: dmstrack
action_scale: 1.0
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
lr: 0.00001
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
out_dir: runs/ppo_v2v4real
checkpoint: checkpoints/v2v4real_ppo.pt
threads: 1
