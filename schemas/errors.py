"""The root of every exception twingrasp raises.

It lives with the vocabulary, at the bottom of the layers, so that the codec's errors can derive from it too;
``services.errors`` re-exports it. Each package's errors stay in that package, each with a secondary base
(``ValueError`` ...) where callers catch one.
"""

from __future__ import annotations


class TwingraspError(Exception):
    """Root of every twingrasp exception."""
