"""Headless OpenGL for MuJoCo's offscreen renderer: EGL (Mesa) first, OSMesa as the fallback.

MuJoCo reads ``MUJOCO_GL`` once, when it is imported, so the backend is chosen here before the first import. A
user's own ``MUJOCO_GL`` is respected. Any failure becomes one :class:`SimError` line that names the Debian
packages to install.
"""

from __future__ import annotations

import ctypes.util
import os
import subprocess
import sys

from nistbench.errors import SimError

PACKAGES = {"egl": "libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0 libgbm1", "osmesa": "libosmesa6"}
HINT = (f"install the Debian packages {PACKAGES['egl']} (MUJOCO_GL=egl) or {PACKAGES['osmesa']} "
        f"(MUJOCO_GL=osmesa)")


_LIBRARIES = {"egl": "EGL", "osmesa": "OSMesa"}
_PROBE = ("import mujoco; m = mujoco.MjModel.from_xml_string('<mujoco/>'); "
          "r = mujoco.Renderer(m, 16, 16); r.update_scene(mujoco.MjData(m)); r.render()")


def choose_backend(*, probe: bool = False) -> str | None:
    """The backend MuJoCo will use: ``MUJOCO_GL`` if set, else egl or osmesa, whichever library is present.
    With ``probe``, each candidate renders one frame in a subprocess first, so a broken EGL (a library without
    its Mesa driver) falls back to OSMesa; the choice is kept in ``MUJOCO_GL`` for this process and workers."""
    chosen = os.environ.get("MUJOCO_GL")
    if chosen:
        return chosen
    candidates = [b for b, lib in _LIBRARIES.items() if ctypes.util.find_library(lib)]
    if not probe or "mujoco" in sys.modules:
        return candidates[0] if candidates else None
    for backend in candidates:
        env = {**os.environ, "MUJOCO_GL": backend, "PYOPENGL_PLATFORM": backend, "LP_NUM_THREADS": "1"}
        try:
            ok = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True,
                                timeout=60).returncode == 0
        except (OSError, subprocess.TimeoutExpired):
            ok = False
        if ok:
            os.environ["MUJOCO_GL"] = backend
            return backend
    return candidates[0] if candidates else None


def import_mujoco():
    """Import mujoco with a headless backend chosen (and LP_NUM_THREADS=1 unless set: one core per worker)."""
    if "mujoco" not in sys.modules:
        backend = choose_backend()
        if backend:
            os.environ["MUJOCO_GL"] = backend
            if backend in ("egl", "osmesa"):
                os.environ.setdefault("PYOPENGL_PLATFORM", backend)
        os.environ.setdefault("LP_NUM_THREADS", "1")
    try:
        import mujoco
    except ImportError as exc:
        if "MUJOCO_GL" in str(exc) or "GL" in str(exc):
            raise SimError(f"MuJoCo cannot load its OpenGL backend ({exc}); {HINT}") from None
        raise SimError(f"MuJoCo is not installed ({exc}); pip install mujoco==4.0.1") from None
    except Exception as exc:  # mujoco raises RuntimeError for an invalid MUJOCO_GL value
        raise SimError(f"MuJoCo cannot start its OpenGL backend "
                       f"(MUJOCO_GL={os.environ.get('MUJOCO_GL', '')!r}: {exc}); {HINT}") from None
    return mujoco


def renderer(model, px: int):
    """A ``mujoco.Renderer`` of ``px`` x ``px`` pixels, or one SimError line saying what to install."""
    mujoco = import_mujoco()
    try:
        return mujoco.Renderer(model, height=px, width=px)
    except Exception as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        backend = os.environ.get("MUJOCO_GL")
        if backend is None:
            raise SimError(f"no headless OpenGL backend for the wrist camera ({first}); {HINT}, or set "
                           f"MUJOCO_GL before anything imports mujoco") from None
        raise SimError(f"cannot create an offscreen OpenGL context with MUJOCO_GL={backend!r} ({first}); "
                       f"{HINT}") from None


def check_rendering(px: int = 16) -> str:
    """Choose the backend (probing EGL, then OSMesa), render one frame of an empty scene; return the backend
    name or raise SimError."""
    choose_backend(probe=True)
    mujoco = import_mujoco()
    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><light pos='0 0 1'/></worldbody></mujoco>")
    r = renderer(model, px)
    try:
        r.update_scene(mujoco.MjData(model))
        r.render()
    except Exception as exc:
        raise SimError(f"offscreen rendering failed with MUJOCO_GL={os.environ.get('MUJOCO_GL')!r} ({exc}); "
                       f"{HINT}") from None
    finally:
        r.close()
    return os.environ.get("MUJOCO_GL", "")
