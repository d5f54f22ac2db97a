# Ground truth of a simulated drive (sov simulate, sov fake rig); see docs/simulator.md.
# One message per 10 ms of true time: the state at header.stamp and every measurement
# made in [header.stamp, header.stamp + 10 ms). header.stamp is on the host timeline.
std_msgs/Header header
int64 scenario_time_ns     # header.stamp - t0 (scenario t = 0)
float64 distance_m         # path distance s of the reference point (vehicle frame origin)
float64 speed_mps
float64 accel_mps2
uint32 segment_index       # route segment under the reference point, counted on across laps
float64 segment_start_m    # its start in s
string road_type           # asphalt, cement, brick, dirt, gravel, muddy
string lighting            # day, night
string gnss_fix            # fix mode the scenario commands: rtk-fixed, rtk-float, single, none
float64 east_m             # GNSS antenna in the local ENU frame of the scenario origin
float64 north_m
float64 up_m
float64 latitude_deg       # GNSS antenna, WGS84
float64 longitude_deg
float64 altitude_m
float64 course_deg         # clockwise from north
SimSamples[] samples       # per device: what it measured in this interval
