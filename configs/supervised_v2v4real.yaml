# Supervised covariance network on V2V4Real (train split only; 5 train sequences held out
# for choosing the epoch by recall; the test split is only reported).
# checkpoints/v2v4real_supervised.pt: this config (epochs 12, stopped after 6 for time),
# epoch 6 chosen by validation recall (0.8583; constant covariance 0.8543). It was trained by
# the learner's former own tracker copy; the env's rollout now used for evaluation gives the
# same validation metrics for it (docs/supervised.md).
data:
  source: v2v4real
  root: ../shared/data/v2v4real  # detections/pointpillars/<split>/{ego,1}, labels/<split>
  split: train
  cavs: [ego, "1"]
  val_sequences: ["0001", "0009", "0016", "0022", "0028"]
  test_split: test  # only read by --report
net:
  num_cavs: 2
  use_positional: true
  use_extra: true
  use_bev: false
  hidden: [256, 128]
  shared: true
  positional:
    num_frequencies: 16
action_scale: 1.0
window: 10
segment_frames: 100
batch_segments: 8
epochs: 20
lr: 0.001
weight_decay: 0.00001
grad_clip: 1.0
gate: 2.0
seed: 0
tracker:  # as a run config (trackenv track --config): preset, overrides, existence
  preset: dmstrack
select: recall
protocol: reference
out_dir: runs/supervised_v2v4real
checkpoint: checkpoints/v2v4real_supervised.pt
