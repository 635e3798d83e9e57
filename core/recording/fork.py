"""The recorder's child process started: forked from this process (Linux), else a fresh
``python -S -c`` interpreter (:class:`_Child`; :func:`prestart` starts one ahead of a run's
set-up). The child's code is :mod:`core.recording.child`; the loop's side,
:class:`core.recording.process.ProcessRecorder`, takes the child started here.

This module imports nothing but the standard library's lightest (no numpy, none of the
writer's modules): ``sonarservo run --record`` forks its child first thing, before the run's
process has imported numpy, the engine or the simulator, so that the parent's pages the two
share are few (each page the parent writes after a fork is copied, a minor fault, in the
parent) and the child imports the writer's modules itself, on the other core, beside the
parent's set-up (docs/PERFORMANCE.md, recproc, session 18).
"""
from __future__ import annotations

import os
import pickle
import struct
import sys
import time
from pathlib import Path
from typing import Any

from core.recording.sched import batch_policy, own_session

_LEN = struct.Struct("<Q")   # a pipe message's length, then its pickle (ring._send, _recv)


def _child_path(root: str) -> str:
    """The recorder's child's ``PYTHONPATH``: the source tree ``root`` first (its ``core``), then
    every directory (or zip) on this process' ``sys.path`` (``PYTHONPATH``'s, the site-packages and what
    their .pth files added): the child runs without ``site`` (``python -S``) and imports from the
    same places as this process."""
    dirs = [root]
    for d in sys.path:
        if d and d not in dirs and os.path.exists(d):
            dirs.append(d)
    return os.pathsep.join(dirs)


#: the child's first code (``python -S -c``): ``core`` a bare package of its folder (its
#: ``__init__``, the numba caches' guard, hashes the tree's sources: ~10-20 ms the child, which
#: runs no compiled code, does not need), then :func:`_child_main`
_BOOT = ("import sys; core = type(sys)('core'); core.__path__ = [{core!r}]; sys.modules['core'] = core; "
         "from core.recording.child import _child_main; _child_main()")


#: the recorder's child forked from this process (Linux; :meth:`_Child._fork`) rather than a
#: fresh interpreter started: it has every module this one imported (all of them, forked from a
#: warm process; forked first thing, as ``sonarservo run --record`` does, it imports the
#: writer's modules itself, beside the parent's own imports), and no interpreter's start-up nor
#: ``site`` of its own to pay. False: always started (``python -S -c _BOOT``), as on other
#: systems, or where the fork fails
FORK = sys.platform.startswith("linux")


def _may_fork() -> bool:
    """Whether the child may be forked now: :data:`FORK`, and no Python thread but the caller
    alive (``threading.active_count() == 1``). A thread of this process' (the console's, the
    live core's server and devices') may hold a lock at the fork (an output buffer's, a
    handler's) that the child's copy would then wait on for ever: with one, the child is
    started instead. Native pools without Python (OpenBLAS's) are fork-safe (their own
    ``pthread_atfork`` handlers)."""
    import threading
    return FORK and threading.active_count() == 1


class _Forked:
    """The :class:`subprocess.Popen` interface (what the recorder and its tests use of it: the
    ``pid``, the pipes ``stdin`` and ``stdout``, ``poll``, ``wait``, ``kill``, ``returncode``)
    of a child :meth:`_Child._fork` forked."""

    def __init__(self, pid: int, stdin: int, stdout: int) -> None:
        self.pid, self.returncode = pid, None
        self.stdin = open(stdin, "wb", buffering=0)
        self.stdout = open(stdout, "rb")

    def poll(self) -> int | None:
        if self.returncode is None:
            try:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:   # (reaped already: os.wait4 in ProcessRecorder.close)
                return self.returncode
            if pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        import subprocess
        end = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if end is not None and time.monotonic() >= end:
                raise subprocess.TimeoutExpired(f"the recorder's child {self.pid}", timeout)
            time.sleep(0.005)
        return self.returncode

    def kill(self) -> None:
        import signal
        if self.poll() is None:
            try:
                os.kill(self.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


class _Child:
    """The recorder's child process started, not yet told its file: forked from this process
    (:data:`FORK`, :meth:`_fork`), else ``python -S -c _BOOT FD`` (:func:`_child_main`, its
    imports under way); the file's lock and the ring, made once the recording is opened, reach
    it later through its socket (``socket.send_fds``), its arguments through its pipe. Started
    by :func:`prestart` ahead of a run's set-up, or by :class:`ProcessRecorder` itself."""

    def __init__(self) -> None:
        import socket
        mine, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            self.proc = self._fork(theirs) if _may_fork() else None
            if self.proc is None:
                self.proc = self._spawn(theirs)
        except BaseException:
            mine.close()
            raise
        finally:
            theirs.close()
        self.sock = mine

    @staticmethod
    def _spawn(theirs: Any) -> Any:
        """``python -S -c _BOOT FD`` (``FD`` the socket ``theirs``)."""
        import subprocess
        root = str(Path(__file__).resolve().parents[2])
        env = dict(os.environ)
        env["PYTHONPATH"] = _child_path(root)
        # without ``site`` (-S: its .pth files, the editable install's finder, ~25 ms of the
        # child's CPU), the directories it would add, this process' own, on its path instead
        return subprocess.Popen(
            [sys.executable, "-S", "-c", _BOOT.format(core=os.path.join(root, "core")), str(theirs.fileno())],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env, cwd=root, pass_fds=(theirs.fileno(),))

    @staticmethod
    def _fork(theirs: Any) -> _Forked | None:
        """The child forked (:func:`_forked_child`), or None where the system refuses (then it
        is started instead). This process' buffered output flushed first (the child's copy of
        the buffers is never written); the garbage collector held across the fork (the child
        freezes what it inherits: nothing of this process' is finalized there)."""
        # what the child's first lines import, imported here once (a look-up in the child then)
        import fcntl  # noqa: F401
        import gc
        import signal  # noqa: F401
        import warnings
        fin_r, fin_w = os.pipe()
        out_r, out_w = os.pipe()
        for f in (sys.stdout, sys.stderr):
            try:
                f.flush()
            except (AttributeError, OSError, ValueError):
                pass
        collecting = gc.isenabled()
        gc.disable()
        try:
            with warnings.catch_warnings():
                # (Python 3.12's warning counts the native threads too: :func:`_may_fork`
                # has made sure that none of them runs Python)
                warnings.simplefilter("ignore", DeprecationWarning)
                pid = os.fork()
        except OSError:
            pid = -1
        if pid == 0:   # the child: never returns
            _forked_child(fin_r, out_w, theirs.fileno())
        if collecting:
            gc.enable()
        os.close(fin_r)
        os.close(out_w)
        if pid < 0:
            os.close(fin_w)
            os.close(out_r)
            return None
        return _Forked(pid, fin_w, out_r)

    def start(self, args: tuple, fds: tuple) -> None:
        """The child told its file: ``fds`` (the lock's, the ring's) through its socket, then
        ``args`` (``_child``'s) through its pipe."""
        import socket
        socket.send_fds(self.sock, [b"f"], list(fds))
        self.sock.close()
        data = pickle.dumps(args, protocol=pickle.HIGHEST_PROTOCOL)
        view = memoryview(_LEN.pack(len(data)) + data)
        out = self.proc.stdin.fileno()
        while view:
            view = view[os.write(out, view):]

    def discard(self) -> None:
        """A child never told its file: ended (it has nothing to write)."""
        self.sock.close()
        self.proc.kill()
        self.proc.wait()
        self.proc.stdin.close()
        self.proc.stdout.close()


_STARTED: list = []   # the child :func:`prestart` started, not yet taken by a ProcessRecorder


def prestart() -> None:
    """Start the recorder's child now (:class:`_Child`), for the
    :class:`~core.recording.process.ProcessRecorder` that this process opens next to take: its
    imports then run on the other core while this process builds its run (``sonarservo run
    --record`` calls this first thing, before numpy is imported: the module docstring), and it
    is ready by the run's first tick. One child is kept; a child not taken ends with this
    process (it reads the end of its pipe and exits, writing nothing). Where it cannot be
    started, the recorder starts its own, as before."""
    if _STARTED and _STARTED[0].proc.poll() is None:
        return
    _STARTED.clear()
    try:
        _STARTED.append(_Child())
    except OSError:
        pass


def _take_child() -> _Child:
    """The child :func:`prestart` started if it is still alive, else one started now."""
    while _STARTED:
        child = _STARTED.pop()
        if child.proc.poll() is None:
            return child
        child.discard()
    return _Child()


def _forked_child(fin: int, out: int, sock: int) -> None:
    """The forked child (:meth:`_Child._fork`), in the copy of the parent's process: what the
    parent's objects hold frozen (``gc.freeze``: none finalized here, a file of theirs closing
    a number this process has reused), the pipes on fds 0 and 1 and the socket on 3 as a
    started child has them, every other fd it inherited closed (another child's pipes, files:
    a parent gone must leave this one reading the end of its pipe); then :func:`_child` and
    gone at once (``os._exit``: it never returns into the parent's code)."""
    code = 1
    try:
        import gc
        import fcntl
        import signal
        own_session()    # (from its first work on, its imports among it: child._child)
        batch_policy()
        gc.freeze()
        gc.enable()
        # the parent's own signal handlers are not this process' (a started child has none)
        signal.set_wakeup_fd(-1)
        for sig in signal.valid_signals():
            try:
                if callable(signal.getsignal(sig)):
                    signal.signal(sig, signal.SIG_DFL)
            except (OSError, ValueError):
                pass
        fin, out, sock = (fcntl.fcntl(fd, fcntl.F_DUPFD, 16) for fd in (fin, out, sock))
        os.dup2(fin, 0)
        os.dup2(out, 1)
        os.dup2(sock, 3)
        try:   # (those open, not every number up to the limit: a million close calls)
            inherited = [int(fd) for fd in os.listdir("/proc/self/fd")]
        except OSError:
            inherited = range(4, 1024)
        for fd in inherited:
            if fd >= 4:
                try:
                    os.close(fd)
                except OSError:
                    pass
        from core.recording.child import _child   # (the writer's modules: imported here, after the fork)
        code = _child(3)
    except BaseException:  # noqa: BLE001 - said, and the process ends
        try:
            import traceback
            traceback.print_exc()
            sys.stderr.flush()
        except BaseException:  # noqa: BLE001
            pass
    finally:
        os._exit(code)
