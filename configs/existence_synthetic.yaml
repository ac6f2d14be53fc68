# Learned track existence score on the synthetic scenarios: the same 4 training sequences of seed 0
# that configs/ppo_lifecycle_synthetic.yaml trains on (held-out: seed 1; test: seed 1000), in the
# V2V4Real layout that learners.existence reads:
#   python -m trackenv synth --out runs/synthetic_data --seed 0 --splits train
#   python -m learners.existence --config configs/existence_synthetic.yaml [--ship]
# writes its fit into runs/existence_synthetic/; --ship copies it over
# checkpoints/synthetic_existence.json, the existence model behind
# configs/ppo_lifecycle_synthetic.yaml (PPO starts from it). The tracker: the multi-sensor KF
# (constant covariance) outputting every live track (min_hits 0), as configs/strict_v2v4real.yaml.
detections:
  - runs/synthetic_data/detections/train/ego
  - runs/synthetic_data/detections/train/1
labels: runs/synthetic_data/labels/train
preset: dmstrack
overrides:
  min_hits: 0
hidden: [32, 32]
steps: 400
batch_size: 8192
lr: 0.01
weight_decay: 0.00001
seed: 0
folds: 2
out_dir: runs/existence_synthetic  # the run: its log and its fit, synthetic_existence.json
checkpoint: checkpoints/synthetic_existence.json  # --ship copies the fit over it
