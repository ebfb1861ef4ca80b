"""Execution: the fixed-rate run loop (read → update → write), its clocks, and the safety guard
every command passes.
"""
