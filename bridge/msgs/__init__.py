"""The Zenoh contract: key expressions, message types and their codec.

The only part of ``bridge`` that other packages import. Imports neither zenoh
nor pymavlink.
"""

from bridge.msgs.codec import MessageDecodeError, decode, decode_any, encode
from bridge.msgs.keys import TOPICS, Keys, Topic, vehicle_name_for_instance
from bridge.msgs.types import *  # noqa: F401,F403  (the message types are the API)
from bridge.msgs.types import ALL_MESSAGE_TYPES, Message

__all__ = [
    "ALL_MESSAGE_TYPES",
    "Keys",
    "Message",
    "MessageDecodeError",
    "TOPICS",
    "Topic",
    "decode",
    "decode_any",
    "encode",
    "vehicle_name_for_instance",
]
