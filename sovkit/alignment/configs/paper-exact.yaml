# The paper's alignment (section III-B), for the `paper-exact` trainer config: `sov align LOGS
# --out DS --config paper-exact`. Deviations of the defaults switched back (docs/vtsyn.md,
# "paper-exact"): the visible range 0.6-20 m measured from the wheel (the paper's s0 is "the
# current position of the vehicle", read by the RTK), s(t) from the RTK speed alone, and a
# keyframe at every camera frame ("we capture visual data at a frequency of 30 fps and extract
# each frame individually").
window:
  d_near: 0.6
  d_far: 20.0
  reference: wheel
  odometry: rtk
  keyframe_every_m: 0
  channels: raw
