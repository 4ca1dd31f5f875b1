# odom_raw: what the base controller (Newman's cRIO) reports.
std_msgs/Header header
float64 left_distance_m
float64 right_distance_m
float64 left_speed_mps
float64 right_speed_mps
float64 gyro_z
