"""Keeping simulator chatter off the terminal and simulator logs out of the working directory.

PyBullet prints from C (``printf``) at import ("pybullet build time: ...") and when a physics client
connects ("argv[0]=", "startThreads", ...). Python-level redirection (``contextlib.redirect_stdout``)
cannot catch that, so `quiet_fds` swaps the process-wide file descriptors 1 and 2 instead. C stdio
buffers its output when stdout is a pipe or file, so the buffers are flushed *before* the descriptors
are put back; otherwise the buffered text would surface later (typically at interpreter exit).

MuJoCo's default log handler appends every warning (e.g. "Nan, Inf or huge value in QACC") to
``MUJOCO_LOG.TXT`` in the current working directory, during simulation steps as well as at model
compile time. MuJoCo 4 exposes the handler's configuration (`mujoco.MjLogConfig`), so
`disable_mujoco_log_file` turns the file off for the process while keeping the console message. That
is global, costs nothing per step, and needs no chdir (which would also move the user's relative paths
under their feet). Older MuJoCo (3.x) has no `MjLogConfig`; there a user warning handler replaces the
default one (which is what writes the file) and forwards the text to Python's `warnings`.

``OVERBENCH_QUIET=0`` disables `quiet_fds` (the MuJoCo log file stays off either way).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
import tempfile
import warnings
from collections.abc import Iterator


def quiet_enabled() -> bool:
    """False when the user set ``OVERBENCH_QUIET`` to 0/false/no/off."""
    return os.environ.get("OVERBENCH_QUIET", "1").strip().lower() not in ("0", "false", "no", "off")


def _flush_c_stdio() -> None:
    try:
        ctypes.CDLL(None).fflush(None)  # fflush(NULL) flushes every C output stream
    except (OSError, AttributeError):  # no libc symbol table (unusual platforms): nothing to flush
        pass


def _flush_all() -> None:
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    _flush_c_stdio()


@contextlib.contextmanager
def quiet_fds() -> Iterator[None]:
    """Send everything written to file descriptors 1 and 2 (C or Python) to a scratch file meanwhile.

    The scratch file is an anonymous temporary file (never in the working directory). If the body
    raises, what was captured is replayed on the real stderr so construction errors stay diagnosable.
    The redirection is process-wide: output from other threads in the meantime is captured too.
    No-op when `quiet_enabled()` is False or the descriptors cannot be duplicated.
    """
    if not quiet_enabled():
        yield
        return
    _flush_all()
    saved: list[int] = []
    try:
        saved.extend(os.dup(fd) for fd in (1, 2))
    except OSError:  # no usable stdout/stderr descriptor (e.g. closed by a daemon): leave it all alone
        for fd in saved:
            os.close(fd)
        yield
        return
    try:
        with tempfile.TemporaryFile() as sink:
            os.dup2(sink.fileno(), 1)
            os.dup2(sink.fileno(), 2)
            try:
                yield
            except BaseException:
                _flush_all()
                os.dup2(saved[1], 2)
                sink.seek(0)
                captured = sink.read()
                if captured:
                    os.write(2, captured)
                raise
            finally:
                _flush_all()
                os.dup2(saved[0], 1)
                os.dup2(saved[1], 2)
    finally:
        for fd in saved:
            os.close(fd)


def import_quietly(module: str) -> None:
    """Import `module` under `quiet_fds` (a no-op after the first import)."""
    if module in sys.modules:
        return
    with quiet_fds():
        __import__(module)


_mujoco_log_configured = False


def _forward_mujoco_warning(message: str) -> None:
    warnings.warn(f"MuJoCo: {message}", RuntimeWarning, stacklevel=2)


def disable_mujoco_log_file() -> None:
    """Stop MuJoCo from writing ``MUJOCO_LOG.TXT`` into the working directory (idempotent, global)."""
    global _mujoco_log_configured
    if _mujoco_log_configured:
        return
    import mujoco

    if hasattr(mujoco, "MjLogConfig"):  # MuJoCo >= 4
        config = mujoco.MjLogConfig.get()
        config.logto_file = False
        config.set()
    elif mujoco.get_mju_user_warning() is None:  # MuJoCo 3.x: replace the default (file-writing) handler
        mujoco.set_mju_user_warning(_forward_mujoco_warning)
    _mujoco_log_configured = True
