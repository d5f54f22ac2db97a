# Bytes exactly as read from a device link, stamped with their host receive time.
std_msgs/Header header
uint8[] data
