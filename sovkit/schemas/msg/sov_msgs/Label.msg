# A label that applies from header.stamp (or from distance_m when >= 0) until the next one.
std_msgs/Header header
float64 distance_m
string road_type
string lighting
string text
