"""eps-rt: real-time steering-torque controller service for rack-assisted EPS over CAN."""

__version__ = "0.1.0"
