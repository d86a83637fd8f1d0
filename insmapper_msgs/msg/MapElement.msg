uint8 DIVIDER=0
uint8 PED_CROSSING=1
uint8 BOUNDARY=2
uint8 CENTERLINE=3
uint32 id                  # index within this message
uint8 category
float32 score              # [0, 1]
bool closed                # true for a polygon (first point == last point)
geometry_msgs/Point[] points   # metres, in header.frame_id
