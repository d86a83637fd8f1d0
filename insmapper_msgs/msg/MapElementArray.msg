std_msgs/Header header
float32 processing_time_ms # receipt of the last image of the set -> publish
MapElement[] elements
