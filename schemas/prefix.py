"""The mission prefix: every key of a mission lives under it, one mission per prefix.

Apart from the topic registry so that the command line can show the default without loading the messages.
"""

DEFAULT_PREFIX = "twingrasp"
