"""A process-shared robust mutex in shared memory (glibc's pthreads through
ctypes): the guard's early notice of its driver's death.

The driver's sampling thread holds the mutex for as long as it lives; the
guard waits for it in a thread of its own.  When the holding thread dies
(SIGKILL included) the kernel releases the mutex at the start of the
thread's exit, before it frees the dying process's memory: the guard wakes
within about a millisecond, where the process's exit (pidfd, end of file on
its pipes) comes only after that memory is freed (measured here: 15-40 ms
for driver_node's 120 MB).
"""

import ctypes
import errno
import mmap
import os

__all__ = ['RobustLock']

_SIZE = 64   # bytes: more than a pthread_mutex_t on any glibc ABI
# The first word of a robust mutex is its futex: the kernel's robust-futex ABI
# (Documentation/locking/robust-futex-ABI) keeps the owner's thread id in its
# low 30 bits, which is how the kernel finds the locks of a dying thread.
_FUTEX_TID_MASK = 0x3FFFFFFF
_PROCESS_SHARED, _ROBUST = 1, 1
_libc = ctypes.CDLL(None, use_errno=True)   # CDLL calls release the GIL while they wait


def _check(rc, what):
    if rc:
        raise OSError(rc, f'{what}: {os.strerror(rc)}')


class RobustLock:
    """The mutex in the shared-memory file ``fd`` (see :meth:`create`)."""

    def __init__(self, fd):
        self.fd = fd
        self._map = mmap.mmap(fd, _SIZE)
        self._mutex = ctypes.c_void_p(ctypes.addressof(ctypes.c_char.from_buffer(self._map)))

    @classmethod
    def create(cls):
        """A new mutex in an anonymous memory file, to pass to a child."""
        fd = os.memfd_create('emv-guard-lock', os.MFD_CLOEXEC)
        os.ftruncate(fd, _SIZE)
        lock = cls(fd)
        attr = ctypes.create_string_buffer(_SIZE)
        _check(_libc.pthread_mutexattr_init(attr), 'pthread_mutexattr_init')
        _check(_libc.pthread_mutexattr_setpshared(attr, _PROCESS_SHARED), 'setpshared')
        _check(_libc.pthread_mutexattr_setrobust(attr, _ROBUST), 'setrobust')
        _check(_libc.pthread_mutex_init(lock._mutex, attr), 'pthread_mutex_init')
        return lock

    def owner(self):
        """Thread id (as in ``/proc/PID/task``) of the holder, or None when free."""
        tid = int.from_bytes(self._map[:4], 'little') & _FUTEX_TID_MASK
        return tid or None

    def acquire(self):
        """Block until the calling thread holds the mutex; True when its
        previous holder died holding it."""
        rc = _libc.pthread_mutex_lock(self._mutex)
        if rc == errno.EOWNERDEAD:
            return True
        _check(rc, 'pthread_mutex_lock')
        return False
