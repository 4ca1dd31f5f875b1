# One segment of DESIGN.md §4.
uint8 LINE=1
uint8 ARC=2
uint8 SPIN_IN_PLACE=3
uint8 REVERSE_LINE=4
uint8 seg_type
# LINE, REVERSE_LINE: start point; ARC: circle centre; SPIN_IN_PLACE: pivot (map frame,
# metres)
geometry_msgs/Point ref_point
# heading at the segment's start, rad, counter-clockwise from +x (REVERSE_LINE: the
# body's, which moves the opposite way)
float64 init_tan_angle
# metres along lines and arcs, radians on spins
float64 length
# 1/radius on arcs (> 0 turns left), 0 on lines, +1/-1 direction on spins
float64 curvature
float64 max_speed
float64 max_spin
float64 max_accel
float64 max_decel
