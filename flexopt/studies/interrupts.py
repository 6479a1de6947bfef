"""SIGINT and SIGTERM during a study run: end promptly, stop the workers, keep the finished points.

:func:`guard` is what the CLI puts around a run::

    with guard():
        run_study(...)            # raises Interrupted(signum) on SIGINT or SIGTERM

Inside it both signals raise :class:`Interrupted` (a ``KeyboardInterrupt``) in
the main thread.  The runner and the backends catch it, call
:func:`acknowledge`, stop the workers (``Backend.close(cancel=True)``), write
what is finished (points are stored as they finish, the tables of the
finished points, the metadata marked incomplete) and re-raise; the CLI exits
with 128 + the signal number (130 for SIGINT, 143 for SIGTERM).

Two things can keep Python's own handling from ending the run, and a
watchdog thread covers both.  It wakes on the signal itself
(:func:`signal.set_wakeup_fd`: even while the main thread is inside C code):

* an exception raised inside a ctypes callback is printed and swallowed
  ("Exception ignored on calling ctypes callback function"): numba's compiler
  runs such callbacks, and SIGINTs during a compile were lost.  Until the
  interrupt is acknowledged, the watchdog raises it again every
  :data:`REPEAT` seconds (``_thread.interrupt_main``);
* cleanup that hangs: after :data:`DEADLINE` seconds the process exits hard
  (the temporary files of atomic writes in flight are removed, child
  processes are killed, ``os._exit(128 + signum)``).  No half-written file is
  left: every result file is written atomically.

Worker processes ignore SIGINT and die on SIGTERM (:func:`worker_signals`);
the parent stops them.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
import time
from typing import Iterator

__all__ = ["Interrupted", "guard", "acknowledge", "worker_signals", "exit_code", "REPEAT", "DEADLINE", "SIGNALS"]

REPEAT = 0.5
"""Seconds after which an unacknowledged interrupt is raised again."""
DEADLINE = 8.0
"""Seconds after the signal at which the process exits hard if it is still running."""
SIGNALS = (signal.SIGINT, signal.SIGTERM)
_DEBUG = bool(os.environ.get("FLEXOPT_DEBUG_INTERRUPTS"))


class Interrupted(KeyboardInterrupt):
    """The run was interrupted by a signal (``signum``: SIGINT or SIGTERM)."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)


def exit_code(exc: BaseException) -> int:
    """The exit code of an interrupted command: 128 + the signal (130 for a plain KeyboardInterrupt)."""
    return 128 + int(getattr(exc, "signum", signal.SIGINT))


class _Guard:
    def __init__(self) -> None:
        self.signum: int | None = None
        self.t_signal = 0.0
        self.acknowledged = False
        self.closing = threading.Event()
        self.lock = threading.RLock()  # the handler may run while the main thread holds it
        self.read_fd, self.write_fd = os.pipe()
        os.set_blocking(self.write_fd, False)

    # -- main thread ----------------------------------------------------------
    def handler(self, signum, frame) -> None:
        if _DEBUG:
            os.write(2, f"[interrupts] handler {signum} at {time.monotonic() - (self.t_signal or time.monotonic()):.2f}\n".encode())
        with self.lock:
            if self.signum is None:
                self.signum, self.t_signal = int(signum), time.monotonic()
        raise Interrupted(self.signum)

    # -- watchdog thread --------------------------------------------------------
    def watch(self) -> None:
        import _thread
        import select

        while not self.closing.is_set():
            ready, _, _ = select.select([self.read_fd], [], [], 0.1)
            if ready:
                try:
                    data = os.read(self.read_fd, 64)
                except OSError:
                    data = b""
                with self.lock:
                    if self.signum is None and data and data[0] in SIGNALS:
                        self.signum, self.t_signal = int(data[0]), time.monotonic()
            with self.lock:
                signum, t0, acked = self.signum, self.t_signal, self.acknowledged
            if signum is None:
                continue
            elapsed = time.monotonic() - t0
            if elapsed >= DEADLINE:
                _hard_exit(signum)
            if not acked and elapsed >= REPEAT * (1 + getattr(self, "repeats", 0)):
                self.repeats = getattr(self, "repeats", 0) + 1
                if _DEBUG:
                    os.write(2, f"[interrupts] repeat {self.repeats} at {elapsed:.2f}\n".encode())
                _thread.interrupt_main(signum)

    def close(self) -> None:
        self.closing.set()
        for fd in (self.read_fd, self.write_fd):
            try:
                os.close(fd)
            except OSError:
                pass


_ACTIVE: _Guard | None = None


def _hard_exit(signum: int) -> None:
    """Last resort: remove temporary files in flight, kill the children, exit with 128 + signum."""
    try:
        from .results import remove_in_flight

        remove_in_flight()
    except Exception:  # noqa: BLE001
        pass
    try:
        import multiprocessing

        for p in multiprocessing.active_children():
            p.kill()
    except Exception:  # noqa: BLE001
        pass
    try:
        os.write(2, f"\ninterrupted ({signal.Signals(signum).name}): exiting now\n".encode())
    except OSError:
        pass
    os._exit(128 + signum)


def acknowledge() -> None:
    """The interrupt reached code that handles it: stop raising it again (the hard deadline stays)."""
    g = _ACTIVE
    if g is not None:
        with g.lock:
            g.acknowledged = True
        if _DEBUG and g.signum is not None:
            os.write(2, f"[interrupts] acknowledged at {time.monotonic() - g.t_signal:.2f}\n".encode())


@contextlib.contextmanager
def guard() -> Iterator[None]:
    """SIGINT and SIGTERM raise :class:`Interrupted` in the main thread, made reliable by a watchdog
    (see the module docstring).  Only in the main thread; elsewhere it does nothing."""
    global _ACTIVE
    if threading.current_thread() is not threading.main_thread() or _ACTIVE is not None:
        yield
        return
    g = _Guard()
    old = {s: signal.getsignal(s) for s in SIGNALS}
    old_fd = signal.set_wakeup_fd(g.write_fd, warn_on_full_buffer=False)
    for s in SIGNALS:
        signal.signal(s, g.handler)
    watchdog = threading.Thread(target=g.watch, name="flexopt-interrupt-watchdog", daemon=True)
    old_hook = sys.unraisablehook

    def unraisable(args) -> None:  # our interrupt, swallowed by a callback: raised again, not worth a traceback
        if not isinstance(args.exc_value, Interrupted):
            old_hook(args)

    sys.unraisablehook = unraisable
    _ACTIVE = g
    watchdog.start()
    try:
        yield
    finally:
        sys.unraisablehook = old_hook
        if _DEBUG and g.signum is not None:
            os.write(2, f"[interrupts] guard exit at {time.monotonic() - g.t_signal:.2f}\n".encode())
        for s, h in old.items():
            signal.signal(s, h)
        signal.set_wakeup_fd(old_fd)
        _ACTIVE = None
        g.closing.set()
        watchdog.join(timeout=1.0)
        g.close()


def worker_signals() -> None:
    """In a worker process: ignore SIGINT (the parent decides), die on SIGTERM, no inherited wakeup fd,
    and die with the parent (Linux ``PR_SET_PDEATHSIG``) so that no worker outlives a killed run."""
    global _ACTIVE
    _ACTIVE = None
    try:
        signal.set_wakeup_fd(-1)
    except (ValueError, OSError):
        pass
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    parent = os.getppid()
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGTERM), 0, 0, 0)  # PR_SET_PDEATHSIG
    except Exception:  # noqa: BLE001 - not Linux
        return
    if os.getppid() != parent:  # the parent died before prctl
        os._exit(1)
