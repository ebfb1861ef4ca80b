"""The paper's experiments: running them as recorded processes, its facts, and the report built
from the recordings.
"""
