"""Recordings: ROS 2 message encoding, the MCAP writer and run recorder, the reader, and recovery
of cut files.
"""
