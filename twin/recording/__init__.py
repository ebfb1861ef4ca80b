"""Recordings: ROS 2 message encoding (``rosmsg``), where encoded messages go (``sinks``: the
``MessageSink`` protocol and ``FanOut``), the MCAP file (``writer``), what a file says about
itself (``metadata``), the run loop's sink (``recorder``), opt-in signal handling
(``signals``), the reader (``reader``), and recovery of cut or damaged files (``recover``).
"""
