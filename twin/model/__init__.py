"""The model of the cell: scenarios (TOML), the URDF generated from the D-H model, the PyBullet
world, and the scenario → planning-problem step.
"""
