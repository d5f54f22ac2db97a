# The paper's rig (Geely Geometry E): edit ports to match your computer (`ls /dev/serial/by-id`).
rig: geometry-e
vehicle: Geely Geometry E
output:
  compression: zstd
devices:
  tire_fr:
    kind: tire-serial
    port: /dev/ttyACM0
    baud: 921600
    format: frame-v1
    wheel: fr
    rate: 500
geometry:
  gnss_antenna: {x: 0.0, y: 0.0}
  cameras: {front: {x: 1.9, height: 1.35, pitch_deg: 12}}
  wheels: {fr: {x: 1.35, y: -0.78}, fl: {x: 1.35, y: 0.78}}
