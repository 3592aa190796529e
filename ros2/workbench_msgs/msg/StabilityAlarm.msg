# A live alarm of the online DSE: raised when it passes a fraction of the critical value.
std_msgs/Header header
uint8 level  # 0 clear, 1 warning (80% of critical), 2 critical (100%)
float64 dse  # the online DSE that raised or cleared it (dimensionless)
float64 fraction  # dse / critical
float64 lag_s  # the causal derivative's lag behind the IMU sample, s
string text  # what happened, for a person
