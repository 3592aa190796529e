# One decision of the expert controller (paper Table I, Algorithm I), at the control rate.
std_msgs/Header header
uint8 condition  # 0 = clear, 1..15 = Table I condition
uint8 group_mask  # ultrasonic groups detecting: bit 0 = group A ... bit 4 = group E
float64 theta_m_deg  # steering angle of the decision, deg (negative = right)
float64 omega_l  # commanded left drive-wheel speed, rad/s
float64 omega_r  # commanded right drive-wheel speed, rad/s
float64 omega_o  # centre-point speed, rad/s
float64 heading_target_deg  # course the controller steers to, deg
float64 speed_scale  # 1 = Table I speeds; below 1 = derated by the stability judgment
float64[5] ranges  # fused group ranges A..E the decision saw, m (inf = no echo)
string phase  # cruise | avoid | pass | return
