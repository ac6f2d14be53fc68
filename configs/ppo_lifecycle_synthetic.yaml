# PPO of the track life cycle (issue 19) with per-track credit on the synthetic scenarios:
# per live track an output-score residual (x track_score_scale on the existence logit) and a
# terminate / confirm decision (trackenv/policy/lifecycle_network.py), each track credited with +p / -p
# for its true / false positive output this frame, the terminate decision with the track's
# own discounted count of true (+1) / false (-1) boxes (learners/ppo_lifecycle.py).
# The tracker: the strict configuration (min_hits 0, the existence model fitted on the same
# training data by configs/existence_synthetic.yaml); the policy starts as the pass-through.
#   python -m learners.ppo_lifecycle --config configs/ppo_lifecycle_synthetic.yaml [--report]
# Train: 4 sequences of seed 0; held-out (iteration and hyperparameter choice): 4 sequences of
# seed 1; reported (--report): 4 test sequences of seed 1000 (docs/notes/lcppo.md).
# Chosen on the held-out seed (docs/notes/lcppo.md): the log score for the score residual,
# 30-frame episodes whose first 15 frames (a fresh tracker's young tracks) are not credited
# (with 10-frame episodes the held-out AMOTA drifted down); term_reward: count (with the
# env's +-p, term_reward: signed, termination found nothing); gamma 0.99 (over 0.9: higher
# held-out peak, smaller fall after it); 16 iterations, the best held-out one kept (held-out
# strict AMOTA peaked at iteration 8-10 on 3 seeds and fell after). Score residual only:
# --set net.score_only=true
data:
  source: synthetic
  synth_seed: 0
  synth_sequences: 4
  synth_val_sequences: 4
  synth_test_seed: 1000
  synth_test_sequences: 4
  synth_frames: 150
tracker:
  preset: dmstrack
  overrides:
    min_hits: 0
  existence: checkpoints/synthetic_existence.json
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
out_dir: runs/ppo_lifecycle_synthetic
checkpoint: checkpoints/synthetic_lifecycle_ppo.pt
threads: 1
collector: local
collector_workers: 1
