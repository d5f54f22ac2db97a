# A CAN or CAN FD frame exactly as received (up to 64 data bytes).
# The first fields are those of can_msgs/msg/Frame; its data is a fixed uint8[8],
# which cannot hold a CAN FD payload, hence this type for buses opened in FD mode.
std_msgs/Header header
uint32 id          # 11- or 29-bit identifier (for error frames: the error class bits)
bool is_rtr
bool is_extended
bool is_error
uint8 dlc          # number of data bytes (0..8 classic, 0..64 FD), as python-can's Message.dlc
bool is_fd
bool brs           # bit rate switch (FD)
bool esi           # error state indicator (FD)
uint8[] data
