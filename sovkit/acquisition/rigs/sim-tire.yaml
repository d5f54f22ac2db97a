# The fake tire of `sov fake tire --link /tmp/sov-sim/tire_fr` (what `sov demo` records).
rig: sim-tire
output:
  compression: zstd
devices:
  tire_fr:
    kind: tire-serial
    port: /tmp/sov-sim/tire_fr
    format: frame-v1
    wheel: fr
    rate: 500
geometry:
  wheels: {fr: {x: 1.35, y: -0.78}}
