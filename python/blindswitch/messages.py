"""The message types of the bus, one class each, made from the ``.msg`` definitions.

    >>> from blindswitch.messages import HandCommand
    >>> cmd = HandCommand(mode=HandCommand.MODE_HOLD)
    >>> HandCommand.decode(cmd.encode()).mode
    1

Numeric arrays are NumPy arrays of the field's type; ``to_dict()`` gives plain lists.
"""

from blindswitch.cdr import load_types

_TYPES = load_types()
globals().update(_TYPES)

#: Every message type by its full name, ``blindswitch_msgs/msg/HandState``.
BY_TYPE_NAME = {cls.TYPE_NAME: cls for cls in _TYPES.values()}

__all__ = sorted(_TYPES) + ["BY_TYPE_NAME"]
