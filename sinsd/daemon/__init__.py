"""The daemon: the one place that wires sources (``inputs``) -> runtime -> publisher, plus
the systemd notify protocol (``sdnotify``). ``wiring.Daemon`` is the entry point.
"""
