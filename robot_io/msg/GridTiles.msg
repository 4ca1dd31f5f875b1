# Changed tiles of a C-space grid, for links where whole maps are too big (WiFi).
std_msgs/Header header
float32 resolution
float64 origin_x
float64 origin_y
uint32 width
uint32 height
# the grid was resized or moved; cells outside the tiles are unknown (-1)
bool reset
map_msgs/OccupancyGridUpdate[] tiles
