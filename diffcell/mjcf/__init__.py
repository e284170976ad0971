"""MJCF builders and batched MJX models of the cell (hexapods, drilling cell, SIA5F).

:func:`import_mjx` is how this package imports ``mujoco.mjx``: MJX prints "Failed to import
warp: ..." and "Failed to import mujoco_warp: ..." on stdout when the optional ``warp-lang``
is not installed (``make run`` does not install it); those two lines are dropped, anything
else printed meanwhile goes through.
"""

from __future__ import annotations

import sys
import threading

_LOCK = threading.Lock()
_DROPPED = ("Failed to import warp", "Failed to import mujoco_warp")


class _DropWarpNotices:
    """A stdout that drops MJX's two notices about the optional warp-lang package."""

    def __init__(self, target):
        self.target, self.dropping = target, False

    def write(self, text: str) -> int:
        # print() writes its arguments, separators and end separately: drop up to the newline
        if self.dropping or text.startswith(_DROPPED):
            self.dropping = "\n" not in text
            return len(text)
        return self.target.write(text)

    def __getattr__(self, name):
        return getattr(self.target, name)


def import_mjx():
    """``mujoco.mjx`` (imported once, without its notices about the optional warp-lang)."""
    if "mujoco.mjx" in sys.modules:
        return sys.modules["mujoco.mjx"]
    with _LOCK:
        saved = sys.stdout
        sys.stdout = _DropWarpNotices(saved)
        try:
            from mujoco import mjx
        finally:
            sys.stdout = saved
    return mjx
