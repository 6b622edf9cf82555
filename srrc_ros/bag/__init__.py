"""Recording, reading and replaying rosbag2-compatible MCAP bags (DESIGN.md section 6)."""
