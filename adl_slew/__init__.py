"""adl_slew: adaptive deflection-limiting input shaping for a slewing flexible testbed."""

__version__ = '0.1.0'
