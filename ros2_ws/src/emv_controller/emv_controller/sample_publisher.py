"""The real-time loop's per-sample topics, published from a process of their own.

At 10 kHz, publishing /emv/measurement and /emv/voltage_command from a
thread of the loop's process cost 41 % missed deadlines (the GIL and the
DDS writes it holds); without them the loop missed 1.4 %.  So the loop
writes each sample as one fixed-size record into a pipe
(:class:`SampleChannel`, a non-blocking ``write`` of 160 bytes, about
2 us); this process reads the pipe and publishes.  A full pipe drops the
sample from the topics, counted by the loop; the loop never waits.  The
process ends when the pipe closes (the loop ended or died).

Records (little-endian doubles): ``kind, n, t, y, i_l, i_u, phi_l, phi_u,
u_l, u_u`` and, for a simulator, the truth ``y, v, phi_l, phi_u, f_gas,
seat``, or for an impact ``kind = 2`` followed by ``t, v, seat``.
"""

import fcntl
import os
import struct
import sys

from emv_common.schema import CLOCK, MEASUREMENT, PLANT_CONTACT, PLANT_TRUTH, VOLTAGE_COMMAND
from emv_common.wire import EMV_QOS

__all__ = ['SampleChannel', 'main']

_SAMPLE, _CONTACT = 1.0, 2.0
_RECORD = struct.Struct('<16d')
_NAN = float('nan')
_F_SETPIPE_SZ = 1031
_PIPE_SIZE = 1 << 20        # bytes: 8000 samples of slack (the default 64 KiB: 500)


class SampleChannel:
    """The loop's end of the pipe: :meth:`sample` and :meth:`contact` never block."""

    def __init__(self, fd):
        self.fd = fd
        os.set_blocking(fd, False)
        try:
            fcntl.fcntl(fd, _F_SETPIPE_SZ, _PIPE_SIZE)
        except OSError:
            pass                # the default size: fewer samples of slack
        self.dropped = 0

    def _put(self, values):
        try:
            os.write(self.fd, _RECORD.pack(*values))
        except (BlockingIOError, BrokenPipeError):
            self.dropped += 1

    def sample(self, m, u_l, u_u, truth=None):
        """Measurement ``m``, the command answering it, and the simulator's truth."""
        tail = truth[2:] if truth is not None else (_NAN,) * 6
        self._put((_SAMPLE, *m, u_l, u_u, *tail))

    def contact(self, c):
        """An impact ``(t, v, seat)`` of the simulator."""
        self._put((_CONTACT, c.t, c.v, float(c.seat)) + (_NAN,) * 12)

    def close(self):
        os.close(self.fd)


def _serve(node, fd, simulated):
    from emv_common.lockstep import ArrayPublisher, ClockPublisher
    meas = ArrayPublisher(node, MEASUREMENT, EMV_QOS)
    cmd = ArrayPublisher(node, VOLTAGE_COMMAND, EMV_QOS)
    if simulated:
        truth = ArrayPublisher(node, PLANT_TRUTH, EMV_QOS)
        contact = ArrayPublisher(node, PLANT_CONTACT, EMV_QOS)
        clock = ClockPublisher(node, CLOCK, EMV_QOS)
    size, pending = _RECORD.size, b''
    while True:
        chunk = os.read(fd, 256 * size)
        if not chunk:
            return
        pending += chunk
        whole = len(pending) - len(pending) % size
        for rec in _RECORD.iter_unpack(pending[:whole]):
            if rec[0] == _CONTACT:
                contact.publish(rec[1:4])
                continue
            n, t = rec[1], rec[2]
            meas.publish(rec[1:8])
            cmd.publish((n, rec[8], rec[9]))
            if simulated:
                clock.publish(t)
                truth.publish((n, t) + rec[10:16])
        pending = pending[whole:]


def main(argv=None):
    """``sample_publisher FD simulator|driver [--ros-args ...]``: publish the pipe's samples."""
    import rclpy
    argv = sys.argv if argv is None else argv
    fd, kind = int(argv[1]), argv[2]
    rclpy.init(args=argv)
    node = rclpy.create_node('realtime_loop_samples')
    try:
        _serve(node, fd, kind == 'simulator')
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
