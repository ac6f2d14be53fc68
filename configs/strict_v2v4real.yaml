# Multi-sensor KF (DMSTrack constant covariance) with false-positive controls, for the `strict`
# evaluation protocol. Every value chosen on the V2V4Real TRAIN split (bench/strict_sweep.py,
# row 4; train strict AMOTA 33.37, reference 41.57); the test split is only reported:
# test strict AMOTA 35.31 (CoBEVT + AB3DMOT 34.44, multi-sensor constant 34.43),
# test reference AMOTA 41.59 (multi-sensor constant 41.80).
#   trackenv track --config configs/strict_v2v4real.yaml \
#     --detections DATA/detections/pointpillars/test/ego DATA/detections/pointpillars/test/1 --out DIR
preset: dmstrack
overrides:
  score_mode: max          # track confidence: max of its matched detection scores
  single_cav_factor: 0.7   # output score x0.7 until a second CAV has matched the track
  birth_score: 0.3         # detections below 0.3 only extend existing tracks
  emit_coasting: false     # tracks not updated in this frame are not output
