"""Message classes by type name (``pkg/msg/Name``), for what is typed at run time (relay, recorder, play).

No rclpy import: ``rosidl_runtime_py`` where ROS is installed, else (the PyPI wheels have
none) the generated message module itself.
"""

from __future__ import annotations

import importlib

from delay_control.core.errors import ConfigError


def message_class(name: str) -> type:
    """Resolve ``pkg/msg/Name`` (or ``pkg/Name``) to the message class.

    Raises:
        ConfigError: The string is malformed or the type is not installed.

    """
    try:
        from rosidl_runtime_py.utilities import get_message  # noqa: PLC0415 -- not in the PyPI wheels
    except ImportError:
        get_message = None
    if get_message is not None:
        try:
            return get_message(name)  # type: ignore[no-any-return]
        except (AttributeError, ImportError, ValueError) as err:
            raise ConfigError(f'message_type {name!r}: {err}') from err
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

