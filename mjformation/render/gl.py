"""Choosing the off-screen OpenGL backend MuJoCo renders with.

MuJoCo's Python bindings pick their GL context class once, when ``mujoco`` is first imported
(``mujoco/rendering/classic/gl_context.py`` reads ``MUJOCO_GL``), and PyOpenGL binds its platform
(``PYOPENGL_PLATFORM``) on its own first import. A running process therefore cannot switch from
EGL to OSMesa: switching needs a fresh process. So this module

* defaults ``MUJOCO_GL`` to ``egl`` (and ``PYOPENGL_PLATFORM`` to match) at import, which
  only takes effect if nothing imported ``mujoco`` / ``dm_control`` before;
* probes a backend in a child ``python -c`` process (:func:`probe_backend`), so a caller that
  has not imported mujoco yet can choose a working backend before the run (:func:`check_gl`);
* turns every failure into :class:`~mjformation.core.errors.RenderError` saying what was tried and
  how to fix it.

Imports nothing heavy (no mujoco, no OpenGL) so it is safe to import first.
"""

from __future__ import annotations

import os
import subprocess
import sys

import mujoco

from mjformation.core.errors import RenderError
from mjformation.core.gl_env import DEFAULT_BACKEND, PLATFORM_OF, default_gl_env

_PROBE = (
    "import mujoco\n"
    "m = mujoco.MjModel.from_xml_string("
    "'<mujoco><worldbody><light pos=\"0 0 2\"/><geom size=\"1\"/></worldbody></mujoco>')\n"
    "d = mujoco.MjData(m); mujoco.mj_forward(m, d)\n"
    "r = mujoco.Renderer(m, 16, 16); r.update_scene(d); img = r.render(); r.close()\n"
    "assert img.shape == (16, 16, 3) and img.max() > 0, 'blank probe image'\n"
    "print('ok')\n"
)
FIX_HINT = (
    "Install an off-screen GL driver (Debian/Ubuntu: `apt-get install libegl1 libgl1-mesa-dri` "
    "for EGL, or `apt-get install libosmesa6` for OSMesa), or set MUJOCO_GL (and "
    "PYOPENGL_PLATFORM) to a backend that works before starting Python, e.g. "
    "`MUJOCO_GL=osmesa PYOPENGL_PLATFORM=osmesa`, or disable the video (render.enabled: false)."
)

_checked: str | None = None  # backend verified in this process


def active_backend() -> str:
    """The backend this process uses (fixed once mujoco is imported) or will use."""
    ctx = sys.modules.get("mujoco.rendering.classic.gl_context")
    if ctx is not None:
        return str(getattr(ctx, "_MUJOCO_GL", "") or "glfw")
    return os.environ.get("MUJOCO_GL", DEFAULT_BACKEND).strip().lower() or "glfw"


def _backend_env(backend: str) -> dict[str, str]:
    env = dict(os.environ)
    env["MUJOCO_GL"] = backend
    platform = PLATFORM_OF.get(backend)
    if platform:
        env["PYOPENGL_PLATFORM"] = platform
    else:
        env.pop("PYOPENGL_PLATFORM", None)
    return env


def probe_backend(backend: str, timeout: float = 60.0) -> tuple[bool, str]:
    """Render a 16x16 image in a child process with ``MUJOCO_GL=backend``.

    Returns (ok, detail): detail is the child's last error line when it failed.
    """
    try:
        proc = subprocess.run([sys.executable, "-c", _PROBE], env=_backend_env(backend),
                              capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return False, f"probe timed out after {timeout:.0f} s"
    if proc.returncode == 0 and proc.stdout.strip().endswith("ok"):
        return True, ""
    lines = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
    return False, lines[-1] if lines else f"exit code {proc.returncode}"


def candidate_backends() -> list[str]:
    """The requested backend first, then egl, osmesa (and glfw when a display exists)."""
    order = [active_backend(), "egl", "osmesa"]
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        order.append("glfw")
    return list(dict.fromkeys(order))


def _in_process_ok() -> tuple[bool, str]:
    try:
        model = mujoco.MjModel.from_xml_string("<mujoco><worldbody/></mujoco>")
        with mujoco.Renderer(model, 16, 16):
            pass
    except Exception as err:  # noqa: BLE001  (any GL failure means "this backend does not work")
        return False, f"{type(err).__name__}: {err}"
    return True, ""


def render_error(backend: str, detail: str) -> RenderError:
    """A RenderError for a failed ``backend``, naming alternatives that work (probed)."""
    tried = [f"MUJOCO_GL={backend} (this process): {detail}"]
    working = []
    for other in candidate_backends():
        if other == backend:
            continue
        ok, why = probe_backend(other)
        tried.append(f"MUJOCO_GL={other} (fresh process): {'works' if ok else why}")
        if ok:
            working.append(other)
    advice = (f"Backend {working[0]!r} works: restart with MUJOCO_GL={working[0]}"
              + (f" PYOPENGL_PLATFORM={PLATFORM_OF[working[0]]}"
                 if working[0] in PLATFORM_OF else "")
              + " (MuJoCo picks its GL backend when first imported, so a running process "
                "cannot switch). " if working else "")
    return RenderError("Off-screen rendering failed. Tried: " + "; ".join(tried) + ". "
                       + advice + FIX_HINT)


def check_gl() -> str:
    """Return the name of a working off-screen backend for this process, or raise RenderError.

    If mujoco is not imported yet, candidates are probed in child processes and the first that
    works is written to ``MUJOCO_GL`` / ``PYOPENGL_PLATFORM`` so the coming import uses it. If
    mujoco is already imported its backend is fixed, so it is tested in process; on failure the
    error names the alternatives that work in a fresh process.
    """
    global _checked
    if _checked is not None:
        return _checked
    if "mujoco" in sys.modules:
        backend = active_backend()
        ok, detail = _in_process_ok()
        if not ok:
            raise render_error(backend, detail)
        _checked = backend
        return backend
    tried = []
    for backend in candidate_backends():
        ok, detail = probe_backend(backend)
        if ok:
            os.environ.update({k: v for k, v in _backend_env(backend).items()
                               if k in ("MUJOCO_GL", "PYOPENGL_PLATFORM")})
            if backend not in PLATFORM_OF:
                os.environ.pop("PYOPENGL_PLATFORM", None)
            _checked = backend
            return backend
        tried.append(f"MUJOCO_GL={backend}: {detail}")
    raise RenderError("No off-screen OpenGL backend works. Tried: " + "; ".join(tried) + ". "
                      + FIX_HINT)


default_gl_env()
