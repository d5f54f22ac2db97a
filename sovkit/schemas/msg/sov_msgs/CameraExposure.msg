# Exposure a camera reported for the frame stamped header.stamp (NaN / -1 where not reported).
std_msgs/Header header
float64 exposure_us
float64 gain
string gain_unit  # "iso" (OAK sensitivity), "percent" (ZED SDK setting), "" unknown
float64 white_balance_k
int32 lens_position
