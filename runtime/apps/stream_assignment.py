"""Which worker of ``graphsim-stream --workers N`` a vehicle belongs to: balanced when it is first
seen, then sticky.

A vehicle is *active* while its worker holds it (its publisher is declared) or one of its messages
is on the way there (waiting in the parent, in the pipe, or queued in the worker and not yet
settled): an active vehicle always goes to its worker, where its history, map and counters live.
A vehicle that is no longer active (forgotten by its worker, nothing on the way) goes back to the
worker it last had while the parent remembers it (``remembered`` ids, least recently active
forgotten first): that worker remembers it too (an id seen twice is established there; the
parent's drops of it while it was not held are counted at its admission there).

An id not remembered goes to the worker with the fewest active vehicles, ties taken in turn, so
vehicles that arrive together (a fleet started at once) alternate: 8 vehicles on 2 workers are 4
and 4 whatever their ids (a hash of the id can put 5 or more of 8 on one worker), and a flood of
one-message ids spreads evenly too. Live vehicles are never moved (their state is in their
worker); the workers even out as vehicles leave and new ones arrive. Deterministic: the same
arrival order gives the same workers. Not thread-safe: the router calls it under its lock.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

REMEMBERED_PER_WORKER = 4096  # as many ids as a worker remembers (its sightings)


@dataclass
class _Route:
    worker: int
    refs: int = 0  # publisher declarations held plus messages not yet settled


class VehicleAssignment:
    """The vehicle -> worker table of the parent (see the module docstring).

    Args:
        workers: Worker processes (indices ``0 .. workers - 1``).
        remembered: Inactive ids whose worker is remembered; default ``REMEMBERED_PER_WORKER`` per worker.
    """

    def __init__(self, workers: int, remembered: int | None = None) -> None:
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers = workers
        self._remembered_cap = REMEMBERED_PER_WORKER * workers if remembered is None else remembered
        self._active: dict[str, _Route] = {}
        self._remembered: OrderedDict[str, _Route] = OrderedDict()
        self._vehicles = [0] * workers  # active vehicles per worker
        self._turn = 0  # where the next tie starts

    def route(self, vehicle: str) -> int:
        """The worker of ``vehicle`` (assigned now if it is neither active nor remembered); it is
        active from now until :meth:`release` leaves it nothing."""
        r = self._active.get(vehicle)
        if r is None:
            r = self._remembered.pop(vehicle, None) or _Route(self._least_loaded())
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

    def release(self, vehicle: str, n: int = 1) -> None:
        """``n`` references of ``vehicle`` ended (settled, lost, undeclared; 0: a message refused);
        with none left it is no longer active."""
        r = self._active.get(vehicle)
        if r is None:
            return
        r.refs -= n
        if r.refs > 0:
            return
        r.refs = 0
        del self._active[vehicle]
        self._vehicles[r.worker] -= 1
        self._remembered[vehicle] = r
        if len(self._remembered) > self._remembered_cap:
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
