import numpy as np
import pytest

import lsm_ocp
from lsm_ocp import load_family, trace_families, trace_family

ENERGY_MAX = 2.0  # J


@pytest.fixture(scope="module")
def in_process():
    """Families 1 and 2 of double-pendulum-s1 to ENERGY_MAX, traced here, by mode."""
    system = lsm_ocp.library.get("double-pendulum-s1")
    return {mode: trace_family(system, mode, ENERGY_MAX, progress=False) for mode in (1, 2)}


def assert_same_family(family, reference):
    assert family.mode == reference.mode
    assert family.stop_reason == reference.stop_reason
    assert np.allclose(family.energies, reference.energies, rtol=0, atol=1e-12)
    assert np.allclose(family.brake_points, reference.brake_points, rtol=0, atol=1e-12)


def test_two_workers_give_the_in_process_families(in_process, tmp_path):
    system = lsm_ocp.library.get("double-pendulum-s1")
    families = trace_families(
        system, modes=(1, 2), workers=2, energy_max=ENERGY_MAX, progress=False, checkpoint=tmp_path
    )
    assert [f.mode for f in families] == [1, 2]
    for family in families:
        assert_same_family(family, in_process[family.mode])
        assert family.system is system and all(m.system is system for m in family.modes)
        saved = load_family(tmp_path / f"double-pendulum-s1-{family.mode}.jsonl")
        assert_same_family(saved, in_process[family.mode])


def test_one_worker_traces_in_process_in_the_order_given(in_process):
    families = trace_families(
        "double-pendulum-s1", modes=(2, 1), workers=1, energy_max=ENERGY_MAX, progress=False
    )
    assert [f.mode for f in families] == [2, 1]
    for family in families:
        assert_same_family(family, in_process[family.mode])


def test_in_memory_models_and_variants_are_traced_by_workers():
    """Workers get the serialized model: a builder argument that is not a param (mass)
    and a with_params variant reach them exactly (no rebuilding by name)."""
    heavier = lsm_ocp.library.double_pendulum("s1", mass=0.5).with_params(stiffness=12.0)
    families = trace_families(heavier, modes=(1, 2), workers=2, energy_max=0.5, progress=False)
    for family in families:
        assert_same_family(family, trace_family(heavier, family.mode, 0.5, progress=False))
        assert not family.system.differences(heavier)


def test_a_file_spec_is_rebuilt_and_worker_errors_name_the_mode(tmp_path):
    source = tmp_path / "model.py"
    source.write_text(
        "import lsm_ocp\n\n\ndef heavier():\n"
        "    return lsm_ocp.library.double_pendulum('s1', mass=0.5)\n"
    )
    spec = f"{source}:heavier"
    families = trace_families(spec, workers=2, energy_max=0.2, progress=False)
    reference = lsm_ocp.library.load(spec)
    for family in families:
        assert_same_family(family, trace_family(reference, family.mode, 0.2, progress=False))
    with pytest.raises(ValueError, match="energy_max") as raised:
        trace_families(spec, workers=2, progress=False)
    assert any("tracing the family of mode" in note for note in raised.value.__notes__)
