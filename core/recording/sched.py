"""The recorder's threads and child as the scheduler sees them (Linux; elsewhere nothing): the
child a session of its own, its threads and the loop's status thread ``SCHED_BATCH``. The
standard library only: the child's start (:mod:`core.recording.fork`), the child
(:mod:`core.recording.child`) and the loop's side (:mod:`core.recording.process`) import it.
"""
from __future__ import annotations

import os


def own_session() -> None:
    """The calling process a session of its own (``os.setsid``; elsewhere, or already a
    session's leader, as it was). Where Linux groups the CPU by session (its autogroup,
    ``/proc/sys/kernel/sched_autogroup_enabled``, on in many distributions' kernels), the
    threads of one session share one session's share of a busy machine: the recorder's child
    in the loop's session took its CPU out of the loop's own share whenever another session
    kept a core busy (its CPU is 0.5-1x the loop's); in a session of its own it takes it from
    its own (docs/PERFORMANCE.md, rec, session 20). Nothing else changes for
    it: it ignores the terminal's Ctrl-C already (``child._child``), and it finishes its file
    at the end of its pipe whenever the parent goes."""
    setsid = getattr(os, "setsid", None)
    if setsid is None:   # pragma: no cover - not POSIX
        return
    try:
        setsid()
    except OSError:   # (a session's leader already: a started child that is one)
        pass


def batch_policy() -> None:
    """The calling thread (and the threads it starts after) scheduled as ``SCHED_BATCH``
    (Linux; elsewhere, or refused, as it was): the same share of the CPU as any thread of
    nice 0, but its wake-ups never preempt the thread running on the core it wakes on (they
    wait for the scheduler's tick, or for a free core). The recorder's child (its main thread
    and the one that sends the file to the disk) and the loop's status thread wake many times
    a second, each for a few ms of work; the lockstep loop, never waiting, is the thread they
    would preempt when no core is free (docs/PERFORMANCE.md, rec, session 20). Its share,
    unlike a nice value or ``SCHED_IDLE``'s, is not cut: under load the child keeps pace with
    the loop, so the ring does not fill and the close does not wait longer."""
    setter = getattr(os, "sched_setscheduler", None)
    if setter is None:   # pragma: no cover - not Linux
        return
    try:
        setter(0, os.SCHED_BATCH, os.sched_param(0))
    except OSError:   # pragma: no cover - refused (a sandbox's seccomp)
        pass
