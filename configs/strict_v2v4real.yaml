# Multi-sensor KF (DMSTrack, constant covariance) with a learned existence score, for the
# `strict` evaluation protocol. Everything chosen on the V2V4Real TRAIN split:
#   python -m learners.existence --config configs/existence_v2v4real.yaml
# fits checkpoints/v2v4real_existence.json behind exactly these overrides (2-fold held-out
# train sequences: strict AMOTA 31.85 -> 36.27 and 29.16 -> 34.74); the test split is only
# reported (README results table).
#   trackenv track --config configs/strict_v2v4real.yaml \
#     --detections DATA/detections/pointpillars/test/ego DATA/detections/pointpillars/test/1 --out DIR
preset: dmstrack
overrides:
  min_hits: 0   # output every live track: the existence score ranks the tentative ones
  max_age: 3    # keep a track through two missed frames
existence: checkpoints/v2v4real_existence.json
