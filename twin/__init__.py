"""The palletizer's digital twin: PyBullet world, scenarios, run loop, recordings and the CLI.

``twin`` is the composition root: it imports ``planner`` and ``drivers``; neither imports it.
"""
