# The dynamic stability index (paper Eq. 5) of one IMU sample, with the Table II limit flags.
std_msgs/Header header
float64 dse  # Eq. (5) in the configured slope-factor mode (dimensionless); critical 7.26
float64[6] terms  # |a_x| |a_y| |a_z| (g), |a_rx| |a_ry| |a_rz| (rad/s^2), paper order
float64 slope_deg  # slope the run is on, deg (climb positive)
float64 slope_factor  # 1 when the factor is off, beta/beta_max when literal
bool exceeded  # dse above the critical value
bool over_a_x  # |a_x| above its Table II limit (1 g)
bool over_a_y  # |a_y| above 0.8 g
bool over_a_z  # |a_z| above 2 g
bool over_a_rx  # |a_rx| above 9 rad/s^2
bool over_a_ry  # |a_ry| above 13 rad/s^2
bool over_a_rz  # |a_rz| above 16 rad/s^2
bool over_beta  # slope above 20 deg
