# Supervised covariance network on helper-3's synthetic scenarios (poses and BEV maps known).
# Train: 16 sequences of seed 0; validation (epoch choice): 4 sequences of seed 1;
# reported: 4 held-out test sequences of seed 1000.
data:
  source: synthetic
  synth_seed: 0
  synth_sequences: 16
  synth_val_sequences: 4
  synth_test_seed: 1000
  synth_test_sequences: 4
  synth_frames: 150
net:
  num_cavs: 2
  use_positional: true
  use_extra: true
  use_bev: true
  hidden: [256, 128]
  shared: false
  bev_channels: 16
  positional:
    num_frequencies: 16
action_scale: 2.0
window: 10
segment_frames: 50
batch_segments: 4
epochs: 20
lr: 0.001
weight_decay: 0.00001
grad_clip: 1.0
gate: 2.0
seed: 0
tracker:          # as a run config (trackenv track --config): preset, overrides, existence
  preset: dmstrack  # the track bank grows as needed (capacity is only the initial slots)
select: amota
protocol: reference
out_dir: runs/supervised_synthetic
checkpoint: checkpoints/synthetic_supervised.pt
