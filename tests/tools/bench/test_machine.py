import json
import platform

import numpy as np
import onnxruntime as ort

from graphsim.tools.bench.machine import ISA_FLAGS, describe, isa_flags, machine_info, parse_cpuinfo

X86 = """processor\t: 0
vendor_id\t: AuthenticAMD
model name\t: AMD EPYC 7B13
flags\t\t: fpu sse2 avx avx2 fma bmi2

processor\t: 1
model name\t: AMD EPYC 7B13
flags\t\t: fpu sse2 avx avx2 fma bmi2 avx512f
"""
SAPPHIRE = (
    "model name\t: Intel(R) Xeon(R) Platinum 8481C\n"
    "flags\t: avx2 fma avx512f avx512bw avx512_vnni avx_vnni amx_tile amx_int8\n"
)
ARM = "processor\t: 0\nBogoMIPS\t: 243.75\nFeatures\t: fp asimd evtstrm aes asimddp i8mm\nCPU part\t: 0xd0c\n"


def test_parse_cpuinfo_reads_the_first_processor():
    model, flags = parse_cpuinfo(X86)
    assert model == "AMD EPYC 7B13"
    assert {"avx2", "fma"} <= flags and "avx512f" not in flags  # the second processor's block is not read
    flags = isa_flags(parse_cpuinfo(X86)[1])
    assert list(flags) == list(ISA_FLAGS)
    assert flags["avx2"] and flags["fma"] and not flags["avx512_vnni"] and not flags["avx_vnni"]
    vnni = isa_flags(parse_cpuinfo(SAPPHIRE)[1])
    assert vnni["avx512_vnni"] and vnni["avx_vnni"] and vnni["amx_int8"] and not vnni["avx_vnni_int8"]
    model, flags = parse_cpuinfo(ARM)
    assert model == "" and isa_flags(flags)["asimddp"] and not isa_flags(flags)["avx2"]
    assert parse_cpuinfo("") == ("", frozenset())


def test_machine_info_reads_the_given_cpuinfo_and_falls_back_without_one(tmp_path):
    path = tmp_path / "cpuinfo"
    path.write_text(X86)
    info = machine_info(path)
    assert info["cpu_model"] == "AMD EPYC 7B13" and info["isa_flags"]["avx2"] and not info["isa_flags"]["avx512f"]
    assert info["onnxruntime"] == ort.__version__ and info["numpy"] == np.__version__
    assert describe(info) == f"AMD EPYC 7B13 (avx2 fma), onnxruntime {ort.__version__}"
    missing = machine_info(tmp_path / "absent")
    assert missing["isa_flags"] is None  # unknown, not "no AVX2"
    assert missing["cpu_model"] == (platform.processor() or platform.machine())
    assert "ISA unknown" in describe(missing)
    json.dumps(machine_info())
