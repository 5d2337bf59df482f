"""Cascaded multicopter control as PX4: position -> velocity -> attitude -> rate -> mixer."""
