"""Benchmark pieces: the bare rclpy echo floor and the plain-Python reference loop."""
