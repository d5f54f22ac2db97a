# City traffic on asphalt and cement: stops, creeping, RTK float under trees, a tire MCU
# that reboots after 40 s and a drifting MCU crystal (clock-sync and gap handling checks).
scenario: stop-and-go
seed: 23
route:
  - {road: asphalt, length: 150, lighting: day}
  - {road: cement, length: 120, lighting: day, turn_deg: 90}
  - {road: asphalt, length: 150, lighting: day, potholes_per_km: 10}
speed:
  - {phase: stop, duration: 3}
  - {phase: accelerate, to: 9.0, accel: 2.0}
  - {phase: cruise, duration: 8}
  - {phase: stop, duration: 5}
  - {phase: creep, speed: 1.5, duration: 10}
  - {phase: accelerate, to: 12.0, accel: 2.0}
  - {phase: cruise, duration: 10}
  - {phase: brake, to: 3.0, decel: 3.0}
  - {phase: cruise, duration: 6}
  - {phase: stop, duration: 4}
tires:
  - wheel: fr
    device: tire_fr
    clock: {counter_start_us: 4294000000, drift_ppm: -120, reset_at: 40.0}
    latency: {base_ms: 0.3, jitter_ms: 3.0, spike_prob: 0.02, spike_ms: 15.0}
gnss:
  quality:
    - {start: 20, end: 35, fix: rtk-float}
    - {start: 50, end: 53, fix: none}
camera: {width: 1280, height: 720, fps: 30}
