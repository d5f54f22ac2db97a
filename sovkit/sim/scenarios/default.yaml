# The packaged default drive (`sov simulate --out drive.mcap`): all six road types of the
# paper by day, three of them again by night, about 1.6 km and 3 min 20 s. Fields: docs/simulator.md.
scenario: campus-loop
seed: 7
description: >
  Six road types by day (asphalt, cement, brick, dirt, gravel, muddy), then asphalt, brick
  and gravel by night; a speed bump, potholes, an RTK float stretch and a short outage.
route:
  - {road: asphalt, length: 300, lighting: day}
  - {road: cement, length: 200, lighting: day, turn_deg: -30}
  - {road: brick, length: 150, lighting: day, turn_deg: 90}
  - {road: dirt, length: 200, lighting: day, potholes_per_km: 8}
  - {road: gravel, length: 150, lighting: day}
  - {road: muddy, length: 100, lighting: day, turn_deg: 60}
  - {road: asphalt, length: 200, lighting: night}
  - {road: brick, length: 150, lighting: night, turn_deg: -120}
  - {road: gravel, length: 150, lighting: night}
events:
  - {kind: bump, at: 120.0, height: 0.07, length: 0.6}
  - {kind: pothole, at: 380.0, y: -0.78, depth: 0.04, length: 0.5, width: 0.6}
speed:
  - {phase: stop, duration: 2}
  - {phase: accelerate, to: 12.0, accel: 1.5}
  - {phase: cruise, distance: 550}
  - {phase: brake, to: 6.0, decel: 2.0}
  - {phase: cruise, distance: 300}
  - {phase: brake, to: 4.0, decel: 1.0}
  - {phase: cruise, distance: 200}
  - {phase: accelerate, to: 11.0, accel: 1.0}
  - {phase: cruise, distance: 350}
  - {phase: stop, duration: 3}
  - {phase: creep, speed: 1.0, duration: 8}
  - {phase: accelerate, to: 8.0, accel: 1.5}
  - {phase: cruise, distance: 60}
  - {phase: stop, duration: 2}
gnss:
  quality:
    - {start: 60, end: 75, fix: rtk-float}
    - {start: 100, end: 104, fix: none}
    - {start: 104, end: 110, fix: single}
camera: {width: 1280, height: 720, fps: 30}
