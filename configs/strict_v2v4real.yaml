# Multi-sensor KF (DMSTrack, constant covariance) with a learned existence score, for the
# `strict` evaluation protocol. Everything chosen on the V2V4Real TRAIN split:
#   python -m learners.existence --config configs/existence_v2v4real.yaml
# fits checkpoints/v2v4real_existence.json behind exactly these overrides (2-fold held-out
# train sequences: strict AMOTA 33.29 -> 37.81 and 30.10 -> 35.30; the life cycle chosen by
# bench/existence_sweep.py); the test split is only reported (README results table).
#   trackenv track --config configs/strict_v2v4real.yaml \
#     --detections DATA/detections/pointpillars/test/ego DATA/detections/pointpillars/test/1 --out DIR
preset: dmstrack
overrides:
  min_hits: 0   # output every live track: the existence score ranks the tentative ones
existence: checkpoints/v2v4real_existence.json
