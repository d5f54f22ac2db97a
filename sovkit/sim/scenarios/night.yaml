# The six road types at night, 60 m each at a steady 8 m/s (about 50 s).
scenario: night-six-roads
seed: 11
route:
  - {road: asphalt, length: 60, lighting: night}
  - {road: cement, length: 60, lighting: night}
  - {road: brick, length: 60, lighting: night}
  - {road: dirt, length: 60, lighting: night}
  - {road: gravel, length: 60, lighting: night}
  - {road: muddy, length: 60, lighting: night}
speed:
  - {phase: accelerate, to: 8.0, accel: 2.0}
  - {phase: cruise, distance: 350}
  - {phase: stop, duration: 1}
