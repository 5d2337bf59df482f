"""PX4 flight modes: custom_mode = (main_mode << 16) | (sub_mode << 24). Pure."""

from __future__ import annotations

MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_AUTOPILOT_PX4 = 12

MODES: dict[str, tuple[int, int]] = {
    "MANUAL": (1, 0),
    "ALTCTL": (2, 0),
    "POSCTL": (3, 0),
    "AUTO.READY": (4, 1),
    "AUTO.TAKEOFF": (4, 2),
    "AUTO.LOITER": (4, 3),
    "AUTO.MISSION": (4, 4),
    "AUTO.RTL": (4, 5),
    "AUTO.LAND": (4, 6),
    "AUTO.FOLLOW_TARGET": (4, 8),
    "AUTO.PRECLAND": (4, 9),
    "ACRO": (5, 0),
    "OFFBOARD": (6, 0),
    "STABILIZED": (7, 0),
}
ALIASES: dict[str, str] = {
    "HOLD": "AUTO.LOITER", "LOITER": "AUTO.LOITER", "TAKEOFF": "AUTO.TAKEOFF", "LAND": "AUTO.LAND",
    "RTL": "AUTO.RTL", "MISSION": "AUTO.MISSION", "READY": "AUTO.READY", "POSITION": "POSCTL",
    "ALTITUDE": "ALTCTL", "STABILIZE": "STABILIZED",
}
_BY_CODE = {v: k for k, v in MODES.items()}


def canonical_mode(name: str) -> str:
    """PX4 mode name (case-insensitive, with aliases such as HOLD); ValueError if unknown."""
    key = name.strip().upper()
    key = ALIASES.get(key, key)
    if key not in MODES:
        raise ValueError(f"unknown PX4 mode {name!r}; known: {', '.join(MODES)} (aliases: {', '.join(ALIASES)})")
    return key


def mode_to_custom(name: str) -> tuple[int, int]:
    """(main_mode, sub_mode) for MAV_CMD_DO_SET_MODE param2/param3."""
    return MODES[canonical_mode(name)]


def custom_mode_to_name(custom_mode: int) -> str:
    main = (custom_mode >> 16) & 0xFF
    sub = (custom_mode >> 24) & 0xFF
    name = _BY_CODE.get((main, sub)) or _BY_CODE.get((main, 0))
    return name if name else f"UNKNOWN({main},{sub})"
