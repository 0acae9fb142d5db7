"""What an FMU declares (FMI 2.0 and 3.0), lenient reading, safe extraction, missing binaries."""

from __future__ import annotations

import gc

import numpy as np
import pytest
from conftest import build_test_fmu, rewrite_fmu
from crane_reference import OUTPUT_NAMES, STATE_NAMES, X0

from fmukf.errors import FMUError
from fmukf.fmu import FmuArchive, FmuValidationWarning, read_description




def test_crane_declares_states_in_derivative_order(crane_fmu):
    d = read_description(crane_fmu)
    assert d.fmi_version in ("2.0", "3.0")
    assert d.state_names == STATE_NAMES
    assert tuple(v.name for v in d.derivatives) == tuple(f"der({n})" for n in STATE_NAMES)
    np.testing.assert_array_equal([v.start for v in d.states], X0)
    assert [v.nominal for v in d.states] == [1.0] * 6
    assert d.input_names == ("u",)
    assert d.output_names == OUTPUT_NAMES
    assert {"m_trolley", "m_load", "length", "g"} <= set(d.parameter_names)
    assert d.variables["m_load"].start == 20.0
    assert d.variables["u"].unit == "N"
    assert d.n_event_indicators == 0
    caps = d.capabilities
    assert caps.model_exchange and caps.co_simulation
    assert caps.provides_directional_derivatives  # FMI 3 spells it in the plural
    assert caps.can_get_and_set_fmu_state and caps.can_serialize_fmu_state
    assert d.default_experiment.stop == 10.0 and d.default_experiment.step == 0.01
    assert d.instantiation_token


@pytest.mark.parametrize("fmi_version", [2, 3])
def test_capabilities_per_interface(fmi_version):
    d = read_description(build_test_fmu("no_directional", fmi_version))
    assert not d.capabilities.provides_directional_derivatives
    cs_only = read_description(build_test_fmu("cs_only_no_state", fmi_version))
    assert cs_only.me_capabilities is None and cs_only.cs_capabilities is not None
    assert not cs_only.capabilities.can_get_and_set_fmu_state
    ball = read_description(build_test_fmu("bouncing_ball", fmi_version))
    assert ball.n_event_indicators == 1


def test_invalid_model_description_is_read_leniently_with_a_warning(crane_fmu2, tmp_path):
    # an attribute the schema does not allow: strict validation fails, the content is fine
    bad = rewrite_fmu(crane_fmu2, tmp_path / "bad.fmu",
                   edit_xml=lambda xml: xml.replace("<fmiModelDescription",
                                                    '<fmiModelDescription bogusAttribute="1"', 1))
    with pytest.warns(FmuValidationWarning, match="bogusAttribute"):
        d = read_description(bad)
    assert d.state_names == STATE_NAMES


def test_zip_slip_member_is_refused_by_name(crane_fmu2, tmp_path):
    evil = rewrite_fmu(crane_fmu2, tmp_path / "evil.fmu", extra=[("../../escape.txt", b"x")])
    with pytest.raises(FMUError, match=r"'\.\./\.\./escape\.txt'"):
        FmuArchive(evil)
    assert not (tmp_path.parent / "escape.txt").exists()
    absolute = rewrite_fmu(crane_fmu2, tmp_path / "abs.fmu", extra=[("/tmp/abs.txt", b"x")])
    with pytest.raises(FMUError, match="/tmp/abs.txt"):
        FmuArchive(absolute)


def test_missing_binary_names_expected_and_present_platforms(crane_fmu2, tmp_path):
    import fmpy

    from fmukf.models import load_fmu_model

    other = rewrite_fmu(crane_fmu2, tmp_path / "win.fmu",
                     rename=lambda n: n.replace(f"binaries/{fmpy.platform}/", "binaries/win64/"))
    with pytest.raises(FMUError) as err:
        load_fmu_model(other)
    msg = str(err.value)
    assert f"binaries/{fmpy.platform}/" in msg and "win64" in msg


def test_extracted_files_are_removed_on_close_and_collection(crane_fmu2):
    archive = FmuArchive(crane_fmu2)
    folder = archive.directory
    assert (folder / "modelDescription.xml").is_file()
    archive.close()
    assert not folder.exists()
    archive = FmuArchive(crane_fmu2)
    folder = archive.directory
    del archive
    gc.collect()
    assert not folder.exists()


def test_not_an_fmu_is_reported(tmp_path):
    missing = tmp_path / "missing.fmu"
    with pytest.raises(FMUError, match="does not exist"):
        read_description(missing)
    text = tmp_path / "text.fmu"
    text.write_text("hello")
    with pytest.raises(FMUError, match="not a ZIP"):
        read_description(text)
