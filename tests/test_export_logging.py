"""The exported estimator FMU's log categories (its own and the plant's, declared once)
and what it logs: the categories named by setDebugLogging only, a numerical failure
with its reason."""

import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
import tomlkit
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave
from fmpy.validation import validate_fmu

from conftest import build_test_fmu
from fmukf.cli import main
from fmukf.export import export_fmu
from fmukf.io import read_csv
from export_setup import FMI, Driven


def _plant_with_log_category(export_work, plant: int) -> Path:
    """A spec on a copy of the crane plant (FMI ``plant``) whose model description declares
    two more log categories, ``logPlantSteps`` and ``log plant 50%`` (a name filter.cfg must
    escape), and again one the estimator declares too."""
    name = "crane.fmu" if plant == 2 else "crane3.fmu"
    with zipfile.ZipFile(export_work / name) as src, \
            zipfile.ZipFile(export_work / f"categories{plant}.fmu", "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "modelDescription.xml":
                text = data.decode()
                assert text.count("<LogCategories>") == 1
                data = text.replace("<LogCategories>", '<LogCategories>\n    <Category '
                                    'name="logPlantSteps" description="steps of the plant"/>\n'
                                    '    <Category name="logStatusError"/>\n'
                                    '    <Category name="log plant 50%"/>').encode()
            dst.writestr(item, data)
    doc = tomlkit.parse((export_work / f"base{plant}.toml").read_text())
    doc["fmu"]["path"] = f"categories{plant}.fmu"
    spec = export_work / f"categories{plant}.toml"
    spec.write_text(tomlkit.dumps(doc))
    return spec


@FMI
def test_the_plant_s_log_categories_are_declared_too_without_duplicates(export_work, fmi):
    """The estimator passes the plant's messages on under the plant's categories: its model
    description declares its own (logStatusDiscard, logStatusError) and then every category
    the plant declares that is not among them, once; FMPy's validation passes, and the FMU
    runs."""
    from fmpy import read_model_description as read

    spec = _plant_with_log_category(export_work, fmi)
    plant = [c.name for c in read(str(export_work / f"categories{fmi}.fmu")).logCategories]
    assert "logPlantSteps" in plant and plant.count("logStatusError") == 2
    fmu = export_fmu(spec, export_work / f"categories_ukf{fmi}.fmu", fmi_version=fmi)
    assert validate_fmu(str(fmu)) == []
    declared = [c.name for c in read(str(fmu)).logCategories]
    assert declared == ["logStatusDiscard", "logStatusError", "logPlantSteps", "log plant 50%"]
    assert {c.name: c.description for c in read(str(fmu)).logCategories}["logPlantSteps"] == \
        "steps of the plant"
    drv = Driven(fmu)
    try:
        assert np.isfinite(drv.run(read_csv(export_work / "meas.csv"), range(3))[:, :-1]).all()
    finally:
        drv.close()


def _fmpy_logger():
    """Callbacks holding FMPy's own FMI 2 logger: FMPy's message-formatting proxy
    (``fmpy.logging.addLoggerProxy``) forwards to the last logger it was given, in the whole
    process, so a test that gives it its own gives it this one back."""
    from fmpy.fmi2 import fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, printLogMessage

    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(printLogMessage)
    return callbacks


_FMPY_LOGGER = _fmpy_logger()


@FMI
def test_set_debug_logging_logs_only_the_categories_named(export_work, fmi):
    """fmiSetDebugLogging with categories and on logs only those (the plant's declared ones
    among the names it takes), with categories and off no longer those, with none all again;
    a name the model description does not declare is fmiError with a message naming it, and
    changes nothing. Messages collected by a logger callback of the host's."""
    from ctypes import byref, c_int

    from fmpy.fmi1 import FMICallException

    fmu = export_fmu(_plant_with_log_category(export_work, fmi), export_work / f"categories_ukf{fmi}.fmu",
                     fmi_version=fmi)
    md = read_model_description(str(fmu))
    slave = (FMU3Slave if fmi == 3 else FMU2Slave)(
        guid=md.guid, unzipDirectory=extract(str(fmu)), instanceName="estimator",
        modelIdentifier=md.coSimulation.modelIdentifier)
    got = []
    if fmi == 2:
        from fmpy.fmi2 import (defaultCallbacks, fmi2CallbackFunctions,
                               fmi2CallbackLoggerTYPE)
        from fmpy.logging import addLoggerProxy

        callbacks = fmi2CallbackFunctions()
        callbacks.logger = fmi2CallbackLoggerTYPE(
            lambda env, name, status, category, message: got.append(
                (category.decode(), message.decode())))
        callbacks.allocateMemory = defaultCallbacks.allocateMemory
        callbacks.freeMemory = defaultCallbacks.freeMemory
        addLoggerProxy(byref(callbacks))   # formats the message's arguments
        slave.instantiate(callbacks=callbacks)
    else:
        slave.instantiate(logMessage=lambda env, status, category, message: got.append(
            (category.decode(), message.decode())))
    raw = slave._functions

    def logged():
        """The categories of an error's message (and in FMI 2 a discard's) that came."""
        got.clear()
        if fmi == 2:
            assert raw["fmi2CancelStep"](slave.component) == 3
            assert raw["fmi2GetStatus"](slave.component, 0, byref(c_int())) == 2
        else:
            assert raw["fmi3EnterEventMode"](slave.component) == 3
        return [category for category, _ in got]

    both = ["logStatusError", "logStatusDiscard"] if fmi == 2 else ["logStatusError"]
    try:
        seen = [logged()]
        slave.setDebugLogging(True, ["logPlantSteps", "log plant 50%"])
        seen.append(logged())
        slave.setDebugLogging(True, ["logStatusError"])
        seen.append(logged())
        slave.setDebugLogging(False, ["logStatusError"])
        seen.append(logged())
        slave.setDebugLogging(True, [])
        seen.append(logged())
        got.clear()
        with pytest.raises(FMICallException, match="SetDebugLogging"):
            slave.setDebugLogging(True, ["logPlantSteps", "logNoSuch"])
        refused = list(got)
        seen.append(logged())
    finally:
        slave.freeInstance()
        slave.freeLibrary()
        shutil.rmtree(slave.unzipDirectory, ignore_errors=True)
        if fmi == 2:   # the proxy forwards to one logger per process: FMPy's again
            from fmpy.logging import addLoggerProxy
            addLoggerProxy(byref(_FMPY_LOGGER))
    assert seen == [both, [], ["logStatusError"], [], both, both]
    assert refused == [("logStatusError", f"fmi{fmi}SetDebugLogging: log category 'logNoSuch' "
                                          f"is not one the model description declares")]


@FMI
def test_numerical_failure_is_fmi_error_with_a_logged_reason(tmp_path, capfd, fmi):
    """RK4 at 1 ms on an eigenvalue of -1e5 blows up: doStep answers Error, the logger (FMI 2's
    logger, FMI 3's logMessage) says why."""
    from fmpy.fmi1 import FMICallException

    shutil.copy(build_test_fmu("stiff_linear", fmi), tmp_path / "plant.fmu")
    assert main(["init", str(tmp_path / "plant.fmu"), "-o", str(tmp_path / "f.toml"),
                 "--integrator", "rk4", "--step", "0.001", "--algorithm", "ekf"],
                isolate=False) == 0
    drv = Driven(export_fmu(tmp_path / "f.toml", tmp_path / "stiff.fmu", fmi_version=fmi))
    try:
        with pytest.raises(FMICallException, match=f"fmi{fmi}DoStep"):
            for k in range(100):
                drv.slave.doStep(k * 0.01, 0.01)
    finally:
        drv.slave.freeInstance()
        shutil.rmtree(drv.dir, ignore_errors=True)
    assert ("[ERROR] t = 0.03: the covariance lost positive definiteness or the state became "
            "non-finite") in capfd.readouterr().out
