"""The simulated physical world: road, vehicle, tire signal, GNSS trajectory and NMEA, camera rendering."""
