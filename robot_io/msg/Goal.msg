# One goal pose; psi None means any final heading will do.
float64 x
float64 y
# heading in rad; ignored unless has_heading
float64 psi
bool has_heading
float64 tolerance_m
