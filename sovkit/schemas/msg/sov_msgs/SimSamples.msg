# The true measurement times of one simulated device inside a SimTruth interval.
string device              # rig device name (tire_fr, gnss, front)
string topic               # the topic these measurements are logged on
int64[] true_ns            # when each one was measured, on the host timeline (ns)
uint32[] sequence          # its MCAP sequence on that topic (tire: sample index, camera: frame, gnss: epoch)
float64[] distance_m       # path distance of the reference point at that instant (m)
