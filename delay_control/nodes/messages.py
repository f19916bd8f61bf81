"""Message classes by type name (``pkg/msg/Name``), for what is typed at run time (relay, recorder, play).

No rclpy import: the generated message modules are imported directly, as the PyPI wheels
have no ``rosidl_runtime_py``.
"""

from __future__ import annotations

import importlib

from delay_control.core.errors import ConfigError


def message_class(name: str) -> type:
    """Resolve ``pkg/msg/Name`` (or ``pkg/Name``) to the message class.

    Raises:
        ConfigError: The string is malformed or the type is not installed.

    """
    parts = name.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or parts[1] != 'msg' or not all(parts):
        raise ConfigError(f'message_type must look like "pkg/msg/Name", got {name!r}')
    try:
        cls = getattr(importlib.import_module(f'{parts[0]}.msg'), parts[2])
    except (ImportError, AttributeError) as err:
        raise ConfigError(f'message_type {name!r} is not installed: {err}') from err
    if not hasattr(cls, '_TYPE_SUPPORT') and not hasattr(type(cls), '_TYPE_SUPPORT'):
        raise ConfigError(f'message_type {name!r} is not a ROS message')
    return cls  # type: ignore[no-any-return]

