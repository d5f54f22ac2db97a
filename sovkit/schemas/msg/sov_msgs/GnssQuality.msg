# One GNSS epoch (the NMEA sentences that share one UTC time) as the receiver reported it.
# Stamped like /gnss/fix: the epoch's UTC time mapped onto the host timeline.
# Floating-point fields are NaN and counts 0 where the receiver did not report them.
std_msgs/Header header

uint8 QUALITY_INVALID = 0
uint8 QUALITY_GPS = 1
uint8 QUALITY_DGPS = 2
uint8 QUALITY_PPS = 3
uint8 QUALITY_RTK_FIXED = 4
uint8 QUALITY_RTK_FLOAT = 5
uint8 QUALITY_DEAD_RECKONING = 6
uint8 QUALITY_MANUAL = 7
uint8 QUALITY_SIMULATION = 8
uint8 quality                 # GGA fix quality; from the GNS/RMC/GLL mode letter when there is no GGA
string quality_source         # sentence that gave it, e.g. "GNGGA", "GPRMC"

int64 utc_ns                  # GNSS UTC time of the epoch, ns since 1970-01-01
string date_source            # "rmc", "zda": the epoch's own date; "carried": an earlier one; "host": host clock

uint16 satellites             # satellites used (largest GGA/GNS count; else distinct GSA ids)
float32 hdop
float32 pdop
float32 vdop
uint8 fix_mode                # GSA: 1 no fix, 2 2D, 3 3D; 0 without GSA
float32 age_of_corrections_s  # age of differential / RTK corrections
string station_id             # differential reference station

float64 altitude_msl_m        # above mean sea level (GGA/GNS)
float64 geoid_separation_m    # geoid above the WGS 84 ellipsoid
float32 std_lat_m             # GST 1-sigma errors
float32 std_lon_m
float32 std_alt_m

float64 speed_mps             # speed over ground (RMC, else VTG)
float64 course_deg            # true course over ground, clockwise from north
string mode_indicator         # RMC/GNS/VTG/GLL mode letters (A, D, F, R, E, N, ...)
string talkers                # talker ids of the merged sentences, e.g. "GN,GP"

uint16 sentences              # sentences merged into this epoch
uint16 epochs_missed          # epochs that did not arrive since the previous one (by UTC time)
