"""rig: acquisition-rig controller and capture pipeline that measures materials."""

__version__ = "0.1.0"
