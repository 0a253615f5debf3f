"""Every benchmark figure says which CPU it came from, including an instruction-set cap set in the environment."""

from __future__ import annotations

from soundact.benchmark import floors


def test_the_cpu_label_names_an_isa_cap(monkeypatch):
    for name in floors.ISA_CAP_VARIABLES:
        monkeypatch.delenv(name, raising=False)
    assert "capped" not in floors.cpu_label()
    monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", "AVX2")
    monkeypatch.setenv("ATEN_CPU_CAPABILITY", "avx2")
    label = floors.cpu_label()
    assert label.endswith("instruction sets capped by ATEN_CPU_CAPABILITY=avx2 ONEDNN_MAX_CPU_ISA=AVX2")
    assert "bf16 emulated" in label  # the cap keeps oneDNN from bf16 whatever the CPU has


def test_the_cpu_model_names_its_family_and_model():
    cpuinfo = ("processor\t: 0\nvendor_id\t: AuthenticAMD\ncpu family\t: 26\nmodel\t\t: 2\nmodel name\t: AMD EPYC\n\n"
               "processor\t: 1\ncpu family\t: 25\nmodel\t\t: 17\nmodel name\t: other\n")
    assert floors.cpu_model(cpuinfo) == "AMD EPYC (family 26 model 2)"
    assert floors.cpu_model("model name\t: Some ARM core\n") == "Some ARM core"  # no x86 family line: the name alone
