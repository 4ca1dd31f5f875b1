std_msgs/Header header
uint32 path_id
# m/s along lines and arcs, rad/s on spins
float64 speed
float64 accel
string stop_reason
