"""The composition layer: the ``twingrasp`` command, the demo, the replay regression and their child processes.

This is the only code that knows both the services and the agents; nothing in ``schemas``, ``services`` or
``agents`` imports it (``tests/test_layers.py`` checks).
"""
