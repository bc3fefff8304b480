"""The machine a benchmark ran on: CPU model, the ISA flags onnxruntime's kernels dispatch on, versions.

Every ``graphsim bench … --json`` report carries :func:`machine_info` under ``"machine"``, so a
number always names its CPU. Which flags matter: onnxruntime's int8 kernels add u8 x s8 products in
int16 with saturation on ``avx2`` / ``avx512f`` without VNNI and in int32 with ``avx512_vnni``,
``avx_vnni`` or ``amx_int8``; its fp32 kernels are FMA3 (``avx2`` + ``fma``) or AVX-512.
"""

from __future__ import annotations

import os
import platform
from collections.abc import Iterable
from importlib import metadata
from pathlib import Path
from typing import Any

# x86 flags (Linux /proc/cpuinfo names) that select onnxruntime's MLAS kernels; ARM: dot product (asimddp), i8mm.
ISA_FLAGS: tuple[str, ...] = (
    "avx2",
    "fma",
    "avx512f",
    "avx512bw",
    "avx512_vnni",
    "avx_vnni",
    "avx_vnni_int8",
    "amx_tile",
    "amx_int8",
    "amx_bf16",
    "asimddp",
    "i8mm",
)
CPUINFO = Path("/proc/cpuinfo")


def parse_cpuinfo(text: str) -> tuple[str, frozenset[str]]:
    """(CPU model name, flags) of the first processor in a Linux ``/proc/cpuinfo`` text.

    x86 names the model in ``model name`` and the flags in ``flags``; ARM in ``Hardware`` /
    ``CPU part`` (often no name at all) and ``Features``. Missing fields give ``""`` / no flags.
    """
    model, flags = "", frozenset[str]()
    for line in text.splitlines():
        key, sep, value = line.partition(":")
        if not sep:
            if model or flags:  # a blank line ends the first processor's block
                break
            continue
        key, value = key.strip(), value.strip()
        if key in ("model name", "Hardware", "Model") and not model:
            model = value
        elif key in ("flags", "Features") and not flags:
            flags = frozenset(value.split())
    return model, flags


def isa_flags(flags: Iterable[str]) -> dict[str, bool]:
    """``{flag: present}`` for every flag of :data:`ISA_FLAGS`."""
    present = set(flags)
    return {name: name in present for name in ISA_FLAGS}


def _version(package: str) -> str | None:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return None


def machine_info(cpuinfo: Path = CPUINFO) -> dict[str, Any]:
    """CPU model, ISA flags, core count and library versions of this machine (JSON-ready).

    Linux reads ``cpuinfo``; elsewhere the model is :func:`platform.processor` and the flags are
    unknown (``isa_flags`` is ``None``: absent is not the same as known to be missing).
    """
    model, flags = "", None
    if cpuinfo.is_file():
        model, parsed = parse_cpuinfo(cpuinfo.read_text(errors="replace"))
        flags = isa_flags(parsed)
    return {
        "cpu_model": model or platform.processor() or platform.machine(),
        "machine": platform.machine(),
        "system": platform.system(),
        "logical_cpus": os.cpu_count(),
        "isa_flags": flags,
        "python": platform.python_version(),
        "onnxruntime": _version("onnxruntime"),
        "numpy": _version("numpy"),
        "torch": _version("torch"),
    }


def describe(info: dict[str, Any]) -> str:
    """One line for tables and plots: ``"AMD EPYC (avx2 fma), onnxruntime 1.32.0"``."""
    flags = info.get("isa_flags")
    isa = "ISA unknown" if flags is None else " ".join(k for k, v in flags.items() if v) or "no listed ISA flags"
    return f"{info['cpu_model']} ({isa}), onnxruntime {info['onnxruntime']}"
