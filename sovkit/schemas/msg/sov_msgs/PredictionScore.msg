# A prediction scored against the realised window once the wheel has crossed its road.
# header.stamp: the keyframe's measured time t0 (as in /vtsyn/predicted).
std_msgs/Header header
string model
uint32 keyframe
string road_type              # label at t0 ('' unknown)
string lighting
builtin_interfaces/Time t1    # the wheel at the near end of the road
builtin_interfaces/Time t2    # ... and at the far end
float64 speed_mps             # mean speed over the realised window
float64 freq_ssim             # cosine similarity of |rfft|, channel mean (sovkit.vtsyn.eval.scores.freq_ssim)
float64 rmse                  # m/s²
string predicted_class        # the road-type classifier on the prediction ('' without --classifier)
string realised_class         # ... and on the realised window
bool classes_agree
float64 latency_ms
bool deadline_met
