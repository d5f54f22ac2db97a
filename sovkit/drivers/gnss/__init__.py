"""RTK GNSS receivers: NMEA 0183 protocol, epochs, UTC, message codecs, the serial driver, NTRIP."""
