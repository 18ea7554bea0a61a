"""Stopping a run on SIGTERM or Ctrl-C without an exception raised inside rclpy."""
import signal


class StopRequest:
    """SIGTERM and Ctrl-C (SIGINT) ask a run to stop; the run stops at its next look.

    Installed before rclpy.init(), whose own handlers shut the context down and then call
    it; without it, rclpy passes SIGTERM on to the default action and this process dies
    with its children still running. It only notes the request: :meth:`check`, at the top
    of every wait of the run (``watch``), raises KeyboardInterrupt there, so that the nodes
    are stopped by the ``finally`` of the run. An exception raised from the signal handler
    itself lands at whatever bytecode runs, inside rclpy too: seen here as a Task half
    built, a timer made on a context already shut down, a stop that did not return.
    """

    def __init__(self):
        self.requested = False

    def install(self) -> None:
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, self._on_signal)

    def _on_signal(self, _signum, _frame) -> None:
        self.requested = True

    def check(self) -> None:
        """KeyboardInterrupt if a stop was asked for."""
        if self.requested:
            raise KeyboardInterrupt


#: The run's stop request (one per process: the signal handlers are process-wide).
STOP = StopRequest()
