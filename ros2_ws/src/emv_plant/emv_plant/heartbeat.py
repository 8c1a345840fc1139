"""The driver's end of the link to its guard (:mod:`emv_plant.guard`), pure Python.

The guard starts the driver with the write end of a pipe and a robust
mutex (:class:`emv_plant.robust_lock.RobustLock`), and puts their file
numbers in the environment variable ``EMV_GUARD_FD`` (``PIPE,LOCK``):

* every sample the driver's sampling loop writes one byte to the pipe
  (:meth:`Link.beat`); the guard trips when none came for its stall limit;
* the first beat takes the mutex in the sampling thread, which holds it for
  as long as it lives: the thread's end, by any cause, wakes the guard;
* when the guard has died the write fails (EPIPE), and when the guard has
  stopped reading, the pipe (``PIPE_SIZE`` bytes) fills: either raises
  :class:`GuardLost`, and the driver goes to its safe state and stops;
* :meth:`Link.close`, after the driver's own switch-off, tells the guard the
  loop ended on purpose (end of file).

Without ``EMV_GUARD_FD`` there is no link and the driver runs unguarded.
"""

import os
import stat

from emv_plant.robust_lock import RobustLock

__all__ = ['ENV', 'GuardLost', 'Link', 'PIPE_SIZE']

ENV = 'EMV_GUARD_FD'
PIPE_SIZE = 4096   # bytes: a stopped guard is noticed after this many samples


class GuardLost(RuntimeError):
    """The guard is gone or no longer reads the heartbeat."""


class Link:
    """The heartbeat pipe's write end ``fd`` (made non-blocking) and the
    guard's :class:`RobustLock` (or None)."""

    def __init__(self, fd, lock=None):
        os.set_blocking(fd, False)   # a full pipe must not stall the sampling loop
        self.fd, self.lock = fd, lock
        self._held = False

    @classmethod
    def from_environment(cls, environ=os.environ):
        """The link named by ``EMV_GUARD_FD``, or None without it; a value that
        is not an open pipe raises ``ValueError`` naming the variable."""
        text = environ.get(ENV, '')
        if not text:
            return None
        try:
            fds = [int(x) for x in text.split(',')]
            if len(fds) > 2 or not stat.S_ISFIFO(os.fstat(fds[0]).st_mode):
                raise ValueError('expected PIPE[,LOCK], PIPE a pipe')
            return cls(fds[0], RobustLock(fds[1]) if len(fds) == 2 else None)
        except (ValueError, OSError) as err:
            raise ValueError(f'environment variable {ENV} = {text!r} is invalid: the guard '
                             f'passes its heartbeat pipe and lock ({err})') from None

    def beat(self):
        """One heartbeat (the first takes the lock in the calling thread);
        raises :class:`GuardLost` when the guard is gone."""
        if self.lock is not None and not self._held:
            self.lock.acquire()
            self._held = True
        try:
            os.write(self.fd, b'.')
        except BrokenPipeError:
            raise GuardLost('the guard has died (its heartbeat pipe is closed)') from None
        except BlockingIOError:
            raise GuardLost(f'the guard has not read the last {PIPE_SIZE} heartbeats') from None

    def close(self):
        """End the heartbeat (the guard reads end of file); idempotent."""
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None
