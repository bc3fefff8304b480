"""Annotating many logs (``graphsim annotate`` with several inputs).

Owns where each output goes (:func:`output_paths`), the resume rule (:func:`run_log`: a log whose
output is finished and current is skipped), a spawn-safe process pool whose workers die with their
parent, the in-process engine, and :func:`annotate_many`; one failing input does not stop the
others. One log is :func:`graphsim.runtime.apps.annotate.annotate_file`; Ray is
:mod:`graphsim.runtime.apps.fleet`.
"""

from __future__ import annotations

import concurrent.futures
import functools
import multiprocessing
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from graphsim.runtime.apps.annotate import annotate_file
from graphsim.runtime.apps.annotate_options import (
    AnnotateFailure,
    AnnotateOptions,
    AnnotateSummary,
    Engine,
    LogOutcome,
    LogStatus,
)
from graphsim.runtime.apps.provenance import stale_reason
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.common.shutdown import die_with_parent, stop_processes, worker_task
from graphsim.runtime.inference.predictor import Predictor
from graphsim.runtime.io.mcap_log import (
    partial_path,
)


def output_paths(inputs: Sequence[str | Path], out: str | Path) -> list[Path]:
    """Where each input's annotated log goes.

    One input: ``out`` is the output file, or a directory (existing, or ending in a separator)
    that receives a file of the input's name. Several inputs: ``out`` is a directory.

    Raises:
        GraphsimInputError: Two inputs with the same name, or an output equal to its input.
    """
    out_s = str(out)
    out = Path(out)
    srcs = [Path(p) for p in inputs]
    if not srcs:
        raise GraphsimInputError("no input logs given")
    as_dir = len(srcs) > 1 or out.is_dir() or out_s.endswith(os.sep)
    if len(srcs) > 1 and out.exists() and not out.is_dir():
        raise GraphsimInputError(f"{out}: several inputs need an output directory, not a file")
    dsts = [out / s.name for s in srcs] if as_dir else [out]
    names = [d.resolve() for d in dsts]
    if len(set(names)) != len(names):
        raise GraphsimInputError("two inputs share a file name; annotate them into different directories")
    for s, d in zip(srcs, dsts, strict=True):
        if s.resolve() == d.resolve():
            raise GraphsimInputError(f"{s}: output path is the input itself; choose another -o")
    return dsts


def _failure(src: str | Path, exc: Exception) -> AnnotateFailure:
    """An input's failure; an unexpected exception (a bug, not bad input) keeps its type in the text."""
    if isinstance(exc, GraphsimInputError):
        return AnnotateFailure(input=str(src), error=str(exc))
    return AnnotateFailure(input=str(src), error=f"{src}: internal error {type(exc).__name__}: {exc}")


def _annotate_one(
    src: str | Path,
    dst: str | Path,
    options: AnnotateOptions,
    predictor: Predictor | None = None,
    progress: Callable[[int], None] | None = None,
) -> AnnotateSummary | AnnotateFailure:
    """:func:`annotate_file` with failures as values, so one input never stops the others.

    Any exception counts (not only bad input): its output was already removed by
    :func:`annotate_file`, and the run still exits non-zero through the failure.
    """
    try:
        return annotate_file(src, dst, options, predictor=predictor, progress=progress)
    except Exception as exc:
        return _failure(src, exc)


def outcome_of_error(src: str | Path, dst: str | Path, exc: Exception) -> LogOutcome:
    """A ``FAILED`` outcome for an exception (a bad input's message, else ``internal error <type>``)."""
    return LogOutcome(str(src), str(dst), LogStatus.FAILED, _failure(src, exc).error)


LogResult = tuple[LogOutcome, AnnotateSummary | None]  # the summary of a log that was annotated


def run_log(
    src: str | Path,
    dst: str | Path,
    options: AnnotateOptions,
    predictor: Predictor,
    resume: bool = True,
    progress: Callable[[int], None] | None = None,
) -> LogResult:
    """One log of a run, the same in this process, a pool worker or a Ray task.

    A ``<dst>.partial`` left by a killed run is removed first (a run owns its outputs). With
    ``resume``, an output that is finished and current (:func:`graphsim.runtime.apps.provenance.stale_reason`)
    is kept and the log skipped; else it is annotated. Never raises on a bad log (the outcome
    says ``FAILED`` with the error); ``KeyboardInterrupt`` and ``TerminatedError`` pass through.
    """
    try:
        partial_path(Path(dst)).unlink(missing_ok=True)  # left by a killed run
        reason: str | None = "overwrite asked"
        if resume:
            reason = stale_reason(
                Path(dst),
                Path(src),
                predictor.model_path,
                predictor.model_id,
                options.output_settings(),
                options.map_path,
            )
            if reason is None:
                return LogOutcome(str(src), str(dst), LogStatus.SKIPPED), None
    except OSError as exc:  # e.g. an unreadable input: annotating it names the file
        reason = f"could not check the output: {exc.strerror or exc}"
    except Exception as exc:
        return outcome_of_error(src, dst, exc), None
    result = _annotate_one(src, dst, options, predictor=predictor, progress=progress)
    if isinstance(result, AnnotateFailure):
        return LogOutcome(str(src), str(dst), LogStatus.FAILED, result.error), None
    return LogOutcome(str(src), str(dst), LogStatus.DONE, reason or ""), result


@functools.lru_cache(maxsize=4)
def cached_predictor(model_path: str | None, intra_op_threads: int) -> Predictor:
    """One loaded model per (model, threads) and process, reused by every log a worker runs."""
    return Predictor(model_path, intra_op_threads=intra_op_threads)


def _pool_task(src: str, dst: str, options: AnnotateOptions, resume: bool) -> LogResult:
    """A log in a pool worker (started with :func:`die_with_parent`)."""
    with worker_task():
        try:
            predictor = cached_predictor(options.model_path, options.intra_op_threads)
        except Exception as exc:
            return outcome_of_error(src, dst, exc), None
        return run_log(src, dst, options, predictor, resume)


def _count_frames(path: Path, topic: str) -> int | None:
    """Messages on ``topic`` per the log's summary statistics (the progress bar's total), else ``None``."""
    from graphsim.runtime.apps.replay import count_messages

    return count_messages(path, topic)


def _run_pool(
    srcs: Sequence[str], dsts: Sequence[Path], options: AnnotateOptions, workers: int, resume: bool, show_progress: bool
) -> list[LogResult]:
    """Logs on a spawn process pool whose workers stop with this process.

    On any exception here (Ctrl-C, SIGTERM as ``TerminatedError``) the queued logs are cancelled
    and the workers get SIGTERM, which unwinds their log and removes its ``.partial``; a worker
    that has not exited after a grace period is killed and its partial removed from here.
    """
    from tqdm import tqdm

    before = set(multiprocessing.active_children())
    results: dict[int, LogResult] = {}
    pool = concurrent.futures.ProcessPoolExecutor(
        max_workers=workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=die_with_parent,
        initargs=(os.getpid(),),
    )
    try:
        with tqdm(total=len(dsts), unit="log", desc="annotate", disable=not show_progress) as bar:
            futures = {
                pool.submit(_pool_task, s, str(d), options, resume): i
                for i, (s, d) in enumerate(zip(srcs, dsts, strict=True))
            }
            for future in concurrent.futures.as_completed(futures):
                i = futures[future]
                try:
                    results[i] = future.result()
                except Exception as exc:  # the worker process died (e.g. killed for memory)
                    results[i] = outcome_of_error(srcs[i], dsts[i], exc), None
                bar.update(1)
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        stop_processes(set(multiprocessing.active_children()) - before)
        for i, d in enumerate(dsts):
            if i not in results:
                partial_path(d).unlink(missing_ok=True)
        raise
    finally:
        pool.shutdown(wait=True)
    return [results[i] for i in range(len(dsts))]


def _run_here(
    srcs: Sequence[str], dsts: Sequence[Path], options: AnnotateOptions, resume: bool, show_progress: bool
) -> list[LogResult]:
    from tqdm import tqdm

    predictor = cached_predictor(options.model_path, options.intra_op_threads)
    results = []
    for src, dst in zip(srcs, dsts, strict=True):
        topic = options.ros2.tracks_topic if options.ros2 is not None else options.tracks_topic
        frames = _count_frames(Path(src), topic) if show_progress else None
        with tqdm(total=frames, unit="frame", desc=Path(src).name, disable=not show_progress) as bar:
            results.append(run_log(src, dst, options, predictor, resume, progress=bar.update))
    return results


def annotate_many(
    inputs: Sequence[str | Path],
    out: str | Path,
    options: AnnotateOptions | None = None,
    workers: int | None = None,
    show_progress: bool = True,
    engine: Engine = Engine.PROCESSES,
    resume: bool = True,
    ray_address: str | None = None,
    cpus_per_task: int = 1,
) -> tuple[AnnotateSummary, list[AnnotateFailure]]:
    """Annotate several logs, skipping those whose output is finished and current.

    Args:
        inputs: Input logs.
        out: See :func:`output_paths`.
        options: Annotation options.
        workers: ``Engine.PROCESSES`` pool size; ``None``: min(inputs, CPU count); 1 runs in
            this process. ``Engine.RAY``: the CPUs of a local Ray (``None``: all), ignored
            with ``ray_address``.
        show_progress: A tqdm bar (frames for one input or one worker, logs otherwise).
        engine: :class:`Engine`.
        resume: Keep outputs that are finished and current (see :func:`run_log`); ``False``
            redoes every log.
        ray_address: ``Engine.RAY``: an existing cluster (``ray://host:10001``, ``auto``);
            ``None`` starts a local Ray.
        cpus_per_task: ``Engine.RAY``: CPUs per log, also its onnxruntime intra-op threads.

    Returns:
        The merged summary of the logs annotated (``logs`` lists every log), and the failures.

    Raises:
        GraphsimInputError: The model cannot be loaded or the output paths are invalid (before
            any log is touched).
        GraphsimInputError: Also ``workers`` < 1.
        MissingExtraError: ``Engine.RAY`` without ``graphsim[fleet]``.
    """
    options = options or AnnotateOptions()
    if workers is not None and workers < 1:  # a Ray of 0 CPUs would never schedule a log
        raise GraphsimInputError(f"--workers (workers) must be >= 1, got {workers}")
    dsts = output_paths(inputs, out)
    srcs = [str(s) for s in inputs]
    start = time.perf_counter()
    if engine is Engine.RAY:
        from graphsim.runtime.apps.fleet import annotate_on_ray

        cached_predictor(options.model_path, 1)  # fail fast, before a cluster is started or reached
        results = annotate_on_ray(
            srcs,
            dsts,
            options,
            address=ray_address,
            num_cpus=workers,
            cpus_per_task=cpus_per_task,
            resume=resume,
            show_progress=show_progress,
        )
    else:
        cached_predictor(options.model_path, options.intra_op_threads)  # fail fast
        workers = min(len(dsts), os.cpu_count() or 1) if workers is None else workers
        if workers == 1 or len(dsts) == 1:
            results = _run_here(srcs, dsts, options, resume, show_progress)
        else:
            results = _run_pool(srcs, dsts, options, workers, resume, show_progress)
    total = AnnotateSummary()
    for outcome, summary in results:
        if summary is not None:
            total.merge(summary)
        if outcome.status is LogStatus.SKIPPED:
            total.skipped.append(outcome.output)
        total.logs.append(outcome)
    total.wall_s = time.perf_counter() - start
    failures = [AnnotateFailure(o.input, o.detail) for o in total.logs if o.status is LogStatus.FAILED]
    return total, failures
