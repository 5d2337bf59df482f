"""MAVLink 2 for the SITL autopilot: UDP links with signing, message handling, telemetry streams.

Encoding/decoding uses pymavlink's generated classes through an explicit
dialect object (pymavlink.dialects.v20.common); the global dialect switch of
pymavlink (environment variables, mavutil.set_dialect) is never used.
"""
