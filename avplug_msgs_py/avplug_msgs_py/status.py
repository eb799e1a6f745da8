"""std_msgs/String <-> one JSON object (status topics such as ``EXECUTIVE_STATUS_TOPIC``).

Convention: ``String.data`` holds exactly one JSON object (UTF-8 text, keys sorted, compact separators). numpy
scalars and arrays are converted to plain numbers / lists; non-finite floats (NaN, inf) become ``null`` because
JSON has no such values (strict parsers reject them).
"""
from __future__ import annotations

import json

from std_msgs.msg import String

from avplug_msgs_py.errors import MessageDecodeError
from avplug_msgs_py.plain import to_plain




def json_to_string_msg(obj: dict) -> String:
    """A dict -> ``std_msgs/String`` with one JSON object. TypeError for a non-dict or a non-serialisable value."""
    if not isinstance(obj, dict):
        raise TypeError(f'json_to_string_msg: expected a dict, got {type(obj).__name__}')
    return String(data=json.dumps(to_plain(obj), sort_keys=True, separators=(',', ':'), allow_nan=False))


def string_msg_to_json(msg: String) -> dict:
    """``std_msgs/String`` -> dict; MessageDecodeError if ``data`` is not valid JSON or not a JSON object."""
    try:
        obj = json.loads(msg.data)
    except (json.JSONDecodeError, TypeError) as exc:
        raise MessageDecodeError(f'String.data: expected one JSON object, got invalid JSON ({exc})') from None
    if not isinstance(obj, dict):
        raise MessageDecodeError(f'String.data: expected a JSON object, got a JSON {type(obj).__name__}')
    return obj
