"""The ``twin`` command line: argument parsing, output, exit codes. Nothing outside this package
imports it.
"""
