# crawler_des_state: Newman's desired state (segment number, lsegDes, xDes, ...).
std_msgs/Header header
uint32 path_id
uint32 seg_index
# metres along lines and arcs, radians on spins
float64 lseg_des
float64 x_des
float64 y_des
float64 psi_des
float64 rho_des
uint8 LINE=1
uint8 ARC=2
uint8 SPIN_IN_PLACE=3
uint8 REVERSE_LINE=4
uint8 seg_type
float64 speed_des
bool done
float64 remaining_m
