"""Busy processes beside a check, the way a CI gate loads the machine
(``--load N`` of the fault drill and the start-up check: 2 load both cores
of this machine)."""

import subprocess
import sys

__all__ = ['Load']


class Load:
    """``n`` busy processes (a spinning Python each) while the context is open."""

    def __init__(self, n):
        self.n, self.procs = int(n), []

    def __enter__(self):
        self.procs = [subprocess.Popen([sys.executable, '-c', 'while True: pass'])
                      for _ in range(self.n)]
        return self

    def __exit__(self, *exc):
        for proc in self.procs:
            proc.kill()
            proc.wait()
