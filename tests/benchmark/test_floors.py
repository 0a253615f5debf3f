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
