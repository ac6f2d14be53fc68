# Learned track existence score on V2V4Real (train split only; the test split is only reported).
#   python -m learners.existence --config configs/existence_v2v4real.yaml [--ship]
# writes its fit into runs/existence_v2v4real/; --ship copies it over
# checkpoints/v2v4real_existence.json, which configs/strict_v2v4real.yaml names.
# The tracker behind it: the multi-sensor KF (constant covariance) that outputs every live
# track (min_hits 0; the life cycle otherwise the preset's, max_age 2); the existence score
# decides how each box ranks. Life cycle chosen by bench/existence_sweep.py (train, held out).
detections:
  - ../shared/data/v2v4real/detections/pointpillars/train/ego
  - ../shared/data/v2v4real/detections/pointpillars/train/1
labels: ../shared/data/v2v4real/labels/train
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
out_dir: runs/existence_v2v4real  # the run: its log and its fit, v2v4real_existence.json
checkpoint: checkpoints/v2v4real_existence.json  # --ship copies the fit over it
