"""The machine facts that results and benchmark figures record (docs/reproducibility.md)."""

import json

import numpy as np

from vpenv import machine
from vpenv.machine import machine_facts, machine_summary, numerics_key


def test_machine_facts_are_json_and_describe_this_process():
    import torch

    facts = machine_facts()
    assert json.loads(json.dumps(facts)) == facts
    assert facts["cpus"] >= 1 and facts["cpu"]
    assert facts["packages"]["numpy"] == np.__version__
    assert facts["torch_cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert facts["avx512"] == ("AVX512F" in facts["numpy_simd"])
    assert set(facts["int8_dot_product"]) <= set(machine.INT8_DOT_FLAGS)
    assert facts["cpu"] in machine_summary(facts)


def test_numerics_key_ignores_the_cpu_name_and_count_but_not_the_kernels_or_versions():
    facts = machine_facts()
    renamed = {**facts, "cpu": "another name", "cpus": 64}
    assert numerics_key(renamed) == numerics_key(facts)
    assert numerics_key({**facts, "numpy_simd": [*facts["numpy_simd"], "AVX512F"]}) != numerics_key(facts)
    assert numerics_key({**facts, "torch_cpu_capability": "DEFAULT"}) != numerics_key(facts)
    assert numerics_key({**facts, "packages": {**facts["packages"], "numpy": "0.0"}}) != numerics_key(facts)


def test_cpu_info_reads_the_model_name_and_flags_and_survives_no_proc(monkeypatch, tmp_path):
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text("processor\t: 0\nmodel name\t: Test CPU 9000\nflags\t\t: fpu avx2 avx512_vnni\n\n")
    real_open = open

    def fake_open(path, *args, **kwargs):
        return real_open(cpuinfo if path == "/proc/cpuinfo" else path, *args, **kwargs)

    monkeypatch.setattr("builtins.open", fake_open)
    name, flags = machine._cpu_info()
    assert name == "Test CPU 9000" and {"avx2", "avx512_vnni"} <= flags

    def no_proc(path, *args, **kwargs):
        raise OSError("no /proc here")

    monkeypatch.setattr("builtins.open", no_proc)
    name, flags = machine._cpu_info()
    assert name and flags == frozenset()


def test_results_record_the_machine(tmp_path):
    from vpenv.cli import main

    out = tmp_path / "r.npz"
    argv = ["replay", "build", "--out", str(out), "--episodes", "1", "--seed", "0", "--no-progress"]
    assert main([*argv, "--env-kwargs", "object_set:boxes", "num_views:4"]) == 0
    card = json.loads(str(np.load(out, allow_pickle=False)["card_json"]))
    assert numerics_key(card["machine"]) == numerics_key(machine_facts())
