"""The in-tire ADXL375 MCU: frame-v1/ascii parsing, the shared sample stream, serial and CAN drivers."""
