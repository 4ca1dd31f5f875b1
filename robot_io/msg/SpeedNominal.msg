# speed_nominal: the profiler's speed along the path (m/s; rad/s on spins).
std_msgs/Header header
uint32 path_id
# m/s along lines and arcs, rad/s on spins
float64 speed
float64 accel
string stop_reason
float64 preview_dt_s
# the speed ahead, one sample every preview_dt_s from now
float64[] preview
