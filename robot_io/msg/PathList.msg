std_msgs/Header header
uint32 path_id
uint32 goal_id
optctl_msgs/PathSegment[] segments
