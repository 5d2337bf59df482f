"""MAVLink <-> Zenoh bridge (MAVROS-like). Other packages import only bridge.msgs."""
