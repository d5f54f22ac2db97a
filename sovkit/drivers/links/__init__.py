"""Device links shared by the driver families: serial ports and CAN buses, and their health counters."""
