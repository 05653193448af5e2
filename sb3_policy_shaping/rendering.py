"""
Offscreen rendering by default on a machine without a display: MuJoCo picks its OpenGL backend from
``MUJOCO_GL`` when it is imported, and its default (GLFW) needs a display.
"""

import ctypes.util
import os


def default_offscreen_rendering() -> str | None:
    """
    Set ``MUJOCO_GL`` to an offscreen backend (``egl``, else ``osmesa``, whichever library is installed) when it is
    unset and there is no display; a value the user set is left alone. Must run before MuJoCo is imported
    (``import sb3_policy_shaping`` calls it first).

    :return: the value of ``MUJOCO_GL`` afterwards (``None`` if unset)
    """
    if "MUJOCO_GL" not in os.environ and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        for backend, library in (("egl", "EGL"), ("osmesa", "OSMesa")):
            if ctypes.util.find_library(library):
                os.environ["MUJOCO_GL"] = backend
                break
    return os.environ.get("MUJOCO_GL")
