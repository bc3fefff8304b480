"""Which worker of ``graphsim-stream --workers N`` a vehicle belongs to: balanced when it is first
seen, then sticky.

A vehicle is *active* while its worker holds it (its publisher is declared) or one of its messages
is on the way there (waiting in the parent, in the pipe, or queued in the worker and not yet
settled): an active vehicle always goes to its worker, where its history, map and counters live.
Live vehicles are never moved.

A vehicle that is not active goes to the worker with the fewest active vehicles, ties taken in
turn, so vehicles that arrive together (a fleet started at once) alternate: 8 vehicles on 2
workers are 4 and 4 whatever their ids (a hash of the id can put 5 or more of 8 on one worker),
a flood of one-message ids spreads evenly too, and as vehicles leave and new ones arrive the
workers even out. The exception: a vehicle that comes back within ``remember_s`` of becoming
inactive goes back to its worker, which still knows it (a one-message id forgotten to make room
for a newcomer is established there at its second message, so a flood cannot keep a real vehicle
new by moving it; the parent's drops of its messages while it was not held are counted at its
admission there; a restarted worker's vehicles return to it). Deterministic: the same arrival
order and instants give the same workers. Not thread-safe: the router calls it under its lock.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

REMEMBERED_PER_WORKER = 4096  # inactive ids remembered per worker at most (as many as a worker's sightings)


@dataclass
class _Route:
    worker: int
    refs: int = 0  # publisher declarations held plus messages not yet settled
    inactive_since_s: float = 0.0  # when refs last fell to 0


class VehicleAssignment:
    """The vehicle -> worker table of the parent (see the module docstring).

    Args:
        workers: Worker processes (indices ``0 .. workers - 1``).
        remember_s: How long an inactive vehicle goes back to its worker, s.
        remembered: Inactive ids remembered at most (least recently inactive forgotten first);
            default ``REMEMBERED_PER_WORKER`` per worker.
    """

    def __init__(self, workers: int, remember_s: float, remembered: int | None = None) -> None:
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        if not remember_s >= 0:
            raise ValueError(f"remember_s must be >= 0, got {remember_s}")
        self.workers = workers
        self._remember_s = remember_s
        self._remembered_cap = REMEMBERED_PER_WORKER * workers if remembered is None else remembered
        self._active: dict[str, _Route] = {}
        self._remembered: OrderedDict[str, _Route] = OrderedDict()  # oldest inactive first
        self._vehicles = [0] * workers  # active vehicles per worker
        self._turn = 0  # where the next tie starts

    def route(self, vehicle: str, now_s: float) -> int:
        """The worker of ``vehicle`` at ``now_s`` (``time.monotonic()``), assigned now unless it is
        active or came back within ``remember_s``; it is active until :meth:`release` leaves it nothing."""
        r = self._active.get(vehicle)
        if r is None:
            r = self._remembered.pop(vehicle, None)
            if r is None or now_s - r.inactive_since_s > self._remember_s:
                r = _Route(self._least_loaded())
            self._activate(vehicle, r)
        return r.worker

    def hold(self, vehicle: str, worker: int, n: int = 1) -> None:
        """``n`` more references of ``vehicle`` on ``worker`` (a queued message, a declaration)."""
        r = self._active.get(vehicle)
        if r is None:  # a worker declares only a vehicle it was sent: active; kept on that worker regardless
            r = self._remembered.pop(vehicle, None) or _Route(worker)
            r.worker = worker
            self._activate(vehicle, r)
        r.refs += n

    def release(self, vehicle: str, now_s: float, n: int = 1) -> None:
        """``n`` references of ``vehicle`` ended at ``now_s`` (settled, lost, undeclared; 0: a
        message refused); with none left it is no longer active."""
        r = self._active.get(vehicle)
        if r is None:
            return
        r.refs -= n
        if r.refs > 0:
            return
        r.refs = 0
        r.inactive_since_s = now_s
        del self._active[vehicle]
        self._vehicles[r.worker] -= 1
        self._remembered[vehicle] = r
        while self._remembered and (
            len(self._remembered) > self._remembered_cap
            or now_s - next(iter(self._remembered.values())).inactive_since_s > self._remember_s
        ):
            self._remembered.popitem(last=False)

    def worker_of(self, vehicle: str) -> int | None:
        """The worker ``vehicle`` is (or was last) routed to; ``None`` if neither active nor remembered."""
        r = self._active.get(vehicle) or self._remembered.get(vehicle)
        return None if r is None else r.worker

    def active_vehicles(self) -> list[int]:
        """Active vehicles per worker."""
        return list(self._vehicles)

    def _activate(self, vehicle: str, r: _Route) -> None:
        self._active[vehicle] = r
        self._vehicles[r.worker] += 1

    def _least_loaded(self) -> int:
        """The worker with the fewest active vehicles, ties in turn."""
        worker = min(range(self.workers), key=lambda w: (self._vehicles[w], (w - self._turn) % self.workers))
        self._turn = (worker + 1) % self.workers
        return worker
