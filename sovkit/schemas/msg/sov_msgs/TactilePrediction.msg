# vtSyn's prediction of the tactile window of the road a camera keyframe saw (`sov record --predict`).
# header.stamp: the keyframe's measured time t0; header.frame_id: the wheel.
std_msgs/Header header
string model                  # run id: run directory name and its diffusion checkpoint sha256 (12 hex)
string sampler                # ddim | ddpm
uint32 steps
uint32 keyframe               # camera frame number in this recording (0-based)
float64 speed_mps             # the speed the model was conditioned on (newest GNSS speed)
float64 lever_arm_m           # x_camera - x_wheel
float64 d_near_m              # the window covers [d_near, d_far] ahead of the camera
float64 d_far_m
builtin_interfaces/Time deadline  # t0 + (lever_arm + d_near) / v: the wheel reaches the near end
float64 latency_ms            # from t0 to the prediction being ready
float64 compute_ms            # of which the model's own time
bool deadline_met
uint32 channels               # 3: radial, tangential, lateral (m/s²)
uint32 length                 # points per channel on the distance grid
float32[] window              # channels x length, row-major
