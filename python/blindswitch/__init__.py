"""The blindswitch bus from Python.

- ``blindswitch.messages``: the typed messages (made from the ``.msg`` definitions) and their
  ROS 2 CDR codec (``blindswitch.cdr``);
- ``blindswitch.keys``: the key rules, ``bs/<rig>/<service>/<topic>``;
- ``blindswitch.bus``: sessions on an open or secured bus, typed publishers and subscribers,
  the control queries and the results;
- ``blindswitch.model`` and ``python -m blindswitch.policy_host``: a model file in NumPy, and
  the policy service that runs it on the bus;
- ``python -m blindswitch.replay``: a recorded trial's ticks through a model file, against
  the outputs the policy on the bus published.
"""

__version__ = "0.1.0"
