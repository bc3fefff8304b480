"""The Ray engine: one Ray task per log, on a local Ray or an existing cluster.

Used by ``graphsim annotate --engine ray`` (:func:`annotate_on_ray`) and, for the per-log jobs
of window preparation, by ``graphsim prepare --engine ray`` (:func:`map_on_ray`).

Each task runs :func:`graphsim.runtime.apps.annotate_pool.run_log`, the function the process engine runs:
the same resume check, the same atomic ``.partial`` → rename, the same output bytes. A Ray worker
process keeps its loaded model across the logs it runs (:func:`cached_predictor`), with as many
onnxruntime intra-op threads as the task was given CPUs.

Failures: a worker process that dies mid-log (killed, out of memory, its node lost) is a system
failure, so Ray reruns the task elsewhere (``max_retries``); the rerun first removes the dead
attempt's ``.partial``. A bad log is not an exception but a ``FAILED`` outcome, never retried,
and the other logs go on. On Ctrl-C or SIGTERM the driver stops the Ray it started or connected
to (which ends this job's tasks) and removes what partials are left; on a Ray that outlives the
call (the process was connected already) it cancels every unfinished task instead (a running one
gets ``KeyboardInterrupt``, which removes its partial) and waits a grace period first.

Inputs, outputs and the model are paths: on a cluster every node must see them (a shared
filesystem) and have graphsim installed. Ray is imported only here, only for this engine.
"""

from __future__ import annotations

import contextlib
import copyreg
import logging
import os
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from google.protobuf.message import Message

from graphsim.runtime.apps.annotate_options import AnnotateOptions, LogOutcome, LogStatus
from graphsim.runtime.apps.annotate_pool import LogResult, cached_predictor, outcome_of_error, run_log
from graphsim.runtime.common.errors import GraphsimInputError, MissingExtraError, install_hint
from graphsim.runtime.io.mcap_log import partial_path
from graphsim.runtime.proto import pb


def _message_from_bytes(name: str, data: bytes) -> Message:
    return getattr(pb, name).FromString(data)


def _reduce_message(message: Message) -> tuple[Callable[[str, bytes], Message], tuple[str, bytes]]:
    return _message_from_bytes, (type(message).__name__, message.SerializeToString(deterministic=True))


# The generated classes name their module 'graphsim_pb2', which pickle cannot import: Ray's task
# arguments and results (lane maps, labels) travel as their wire bytes instead. This module is
# imported by the driver and by every worker that runs one of its remote functions.
for _name in pb.DESCRIPTOR.message_types_by_name:
    copyreg.pickle(getattr(pb, _name), _reduce_message)

CANCEL_GRACE_S = 3.0  # how long cancelled tasks get to unwind before the driver stops waiting
MAX_RETRIES = 3  # reruns of a log whose worker process died


def import_ray() -> Any:
    """The ``ray`` module, with Ray's usage reporting off unless the user turned it on.

    Raises:
        MissingExtraError: Ray is not installed (the ``fleet`` extra).
    """
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no phoning home from a batch job either
    try:
        import ray
    except ImportError as exc:
        raise MissingExtraError(f"'ray' is not installed; the Ray engine needs it: {install_hint('fleet')}") from exc
    return ray


@contextlib.contextmanager
def ray_session(address: str | None, num_cpus: int | None) -> Any:
    """Use the Ray this process is already connected to, else connect to ``address`` or start a
    local Ray bound to 127.0.0.1 with ``num_cpus`` CPUs (no dashboard, workers at this process's
    priority unless ``RAY_worker_niceness`` says otherwise); disconnect on exit only from a Ray
    this call connected to."""
    ray = import_ray()
    if ray.is_initialized():
        yield ray
        return
    if address is None:
        # Ray runs its workers at nice 15 by default; a local Ray of this run's own runs them at
        # this process's priority, as the process engine does (else any other load starves them).
        os.environ.setdefault("RAY_worker_niceness", "0")
        ray.init(
            address="local",  # a new Ray of this run's own, never another user's found on the machine
            num_cpus=num_cpus,
            include_dashboard=False,
            _node_ip_address="127.0.0.1",
            logging_level=logging.WARNING,
            log_to_driver=False,
        )
    else:
        ray.init(address=address, logging_level=logging.WARNING)
    try:
        yield ray
    finally:
        ray.shutdown()


def _task_threads() -> int:
    """onnxruntime intra-op threads of this Ray task: the CPUs Ray assigned it (at least 1)."""
    import ray

    return max(1, int(ray.get_runtime_context().get_assigned_resources().get("CPU", 1)))


def annotate_task(src: str, dst: str, options: AnnotateOptions, resume: bool) -> LogResult:
    """One log in a Ray worker (the remote function's body)."""
    options = replace(options, intra_op_threads=_task_threads())
    try:
        predictor = cached_predictor(options.model_path, options.intra_op_threads)
    except Exception as exc:
        return outcome_of_error(src, dst, exc), None
    return run_log(src, dst, options, predictor, resume)


def _lost(src: str, dst: Path, exc: Exception) -> LogResult:
    """A log whose task failed in Ray itself (its worker died on every try, or it was cancelled)."""
    return LogOutcome(src, str(dst), LogStatus.FAILED, f"{src}: Ray task failed: {type(exc).__name__}: {exc}"), None


def annotate_on_ray(
    srcs: Sequence[str],
    dsts: Sequence[Path],
    options: AnnotateOptions,
    address: str | None = None,
    num_cpus: int | None = None,
    cpus_per_task: int = 1,
    resume: bool = True,
    show_progress: bool = True,
    max_retries: int = MAX_RETRIES,
) -> list[LogResult]:
    """Annotate ``srcs`` into ``dsts``, one Ray task per log, results in input order.

    Args:
        srcs: Input logs.
        dsts: Their outputs (:func:`graphsim.runtime.apps.annotate_pool.output_paths`).
        options: Annotation options (``intra_op_threads`` is replaced by ``cpus_per_task``).
        address: An existing Ray cluster; ``None`` starts a local Ray (unless this process is
            already connected to one, which is then used).
        num_cpus: CPUs of a local Ray (``None``: all of this machine's).
        cpus_per_task: Ray CPUs per log, and its onnxruntime threads.
        resume: Skip logs whose output is finished and current.
        show_progress: A tqdm bar counting logs.
        max_retries: Reruns of a log whose worker process died.
    """
    from tqdm import tqdm

    if cpus_per_task < 1:
        raise GraphsimInputError(f"--cpus-per-task (cpus_per_task) must be >= 1, got {cpus_per_task}")
    results: dict[int, LogResult] = {}
    # A Ray this call starts or connects to is shut down on the way out, which ends every task of
    # this job; cancelling them first races with tasks finishing (a Ray bug that aborts the driver
    # process), so only a Ray that outlives this call gets its tasks cancelled.
    cancel_on_stop = import_ray().is_initialized()
    try:
        with ray_session(address, num_cpus) as ray:
            remote = ray.remote(annotate_task).options(
                num_cpus=cpus_per_task, max_retries=max_retries, retry_exceptions=False
            )
            pending = {
                remote.remote(s, str(d), options, resume): i for i, (s, d) in enumerate(zip(srcs, dsts, strict=True))
            }
            try:
                with tqdm(total=len(srcs), unit="log", desc="annotate (ray)", disable=not show_progress) as bar:
                    while pending:
                        ready, _ = ray.wait(list(pending), num_returns=1)
                        for ref in ready:
                            i = pending.pop(ref)
                            try:
                                results[i] = ray.get(ref)
                            except ray.exceptions.RayError as exc:
                                results[i] = _lost(srcs[i], dsts[i], exc)
                            bar.update(1)
            except BaseException:
                if cancel_on_stop:
                    for ref in pending:
                        with contextlib.suppress(Exception):
                            ray.cancel(ref)  # a running task gets KeyboardInterrupt: its partial is removed
                    with contextlib.suppress(Exception):
                        ray.wait(list(pending), num_returns=len(pending), timeout=CANCEL_GRACE_S)
                raise
    except BaseException:
        # After the cancelled tasks unwound, or Ray stopped: a worker that did not unwind in time, or
        # was killed by the shutdown, left its partial.
        for i, d in enumerate(dsts):
            if i not in results:
                partial_path(d).unlink(missing_ok=True)
        raise
    return [results[i] for i in range(len(srcs))]


def _apply(fn: Callable[[Any], Any], item: Any) -> Any:
    """The remote body of :func:`map_on_ray` (any callable, partials included)."""
    return fn(item)


def map_on_ray(
    fn: Callable[[Any], Any],
    items: Sequence[Any],
    desc: str = "",
    address: str | None = None,
    num_cpus: int | None = None,
    show_progress: bool = True,
    max_retries: int = MAX_RETRIES,
) -> list[Any]:
    """``[fn(x) for x in items]`` with one Ray task per item (one CPU each), in order.

    A task whose worker dies is rerun; an exception raised by ``fn`` is raised here as itself
    (e.g. a ``GraphsimInputError`` naming the log), after the other tasks are cancelled.
    """
    from tqdm import tqdm

    with ray_session(address, num_cpus) as ray:
        remote = ray.remote(_apply).options(num_cpus=1, max_retries=max_retries, retry_exceptions=False)
        refs = [remote.remote(fn, x) for x in items]
        index = {ref: i for i, ref in enumerate(refs)}
        results: dict[int, Any] = {}
        pending = list(refs)
        try:
            with tqdm(total=len(refs), desc=f"{desc} (ray)", unit="log", disable=not show_progress, leave=False) as bar:
                while pending:
                    ready, pending = ray.wait(pending, num_returns=1)
                    for ref in ready:
                        try:
                            results[index[ref]] = ray.get(ref)
                        except ray.exceptions.RayTaskError as exc:
                            cause = getattr(exc, "cause", None)
                            raise (cause if isinstance(cause, Exception) else exc) from None
                        bar.update(1)
        except BaseException:
            # The tasks are pure (no files): the shutdown of the session that owns this Ray ends
            # them, and cancelling them here would race with their completion (see annotate_on_ray).
            raise
    return [results[i] for i in range(len(refs))]


def ray_log_map(address: str | None = None, num_cpus: int | None = None, show_progress: bool = True) -> Any:
    """A ``graphsim.train.data.sampling.LogMap`` on Ray: ``prepare_dataset(..., map_logs=ray_log_map())``.

    Call it inside :func:`ray_session` so that the several maps of one preparation share one Ray.
    """

    def run(fn: Callable[[Any], Any], items: Sequence[Any], desc: str) -> list[Any]:
        return map_on_ray(fn, items, desc, address=address, num_cpus=num_cpus, show_progress=show_progress)

    return run
