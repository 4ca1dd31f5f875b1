float64 x
float64 y
# heading in rad; ignored unless has_heading
float64 psi
bool has_heading
float64 tolerance_m
