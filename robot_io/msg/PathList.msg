# path_list: the planner's segment list; path_id changes with every new plan.
std_msgs/Header header
uint32 path_id
optctl_msgs/PathSegment[] segments
uint32 goal_id
bool from_robot
