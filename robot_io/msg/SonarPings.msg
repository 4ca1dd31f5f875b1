# One range per sonar of the robot profile's ring, metres; >= range_max means no echo.
std_msgs/Header header
float32[] ranges
float32 range_min
float32 range_max
