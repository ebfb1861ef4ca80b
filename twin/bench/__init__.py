"""Benchmarks that print measured figures (``twin bench WHAT``): planning, control loop, bus,
recording.
"""
