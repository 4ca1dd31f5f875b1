# sonar_pings: one range per sonar of the robot profile's ring, in metres.
std_msgs/Header header
float32[] ranges
float32 range_min
float32 range_max
