# The goal to drive to now: any one of the alternatives will do.
std_msgs/Header header
uint32 goal_id
optctl_msgs/Goal[] alternatives
uint32 index
uint32 count
