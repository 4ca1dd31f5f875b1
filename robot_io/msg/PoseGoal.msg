# pose_goal: the goal to drive to now.
std_msgs/Header header
uint32 goal_id
optctl_msgs/Goal[] alternatives
uint32 index
uint32 count
