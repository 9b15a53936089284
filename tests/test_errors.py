"""One error base for the three packages, each error also the fitting built-in."""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

import drivefiles
import rig_models
import rigdrive
from drivefiles import DriveFileError, RigdriveError
from rig_models import ModelFileError, load_model
from rigdrive import errors


def _error_classes() -> list[type[BaseException]]:
    """Every exception class defined in drivefiles, rig_models and rigdrive (GUI included)."""
    found: dict[str, type[BaseException]] = {}
    for package in (drivefiles, rig_models, rigdrive):
        names = [package.__name__] + [m.name for m in pkgutil.walk_packages(
            package.__path__, package.__name__ + ".")]
        for name in names:
            if name.endswith(".__main__"):  # runs the CLI when imported
                continue
            module = importlib.import_module(name)
            for _, value in inspect.getmembers(module, inspect.isclass):
                if issubclass(value, BaseException) and value.__module__ == name:
                    found[f"{name}.{value.__qualname__}"] = value
    return list(found.values())


def test_every_error_of_the_three_packages_has_the_one_base_and_a_builtin() -> None:
    classes = _error_classes()
    assert len(classes) >= 20  # the walk found the packages' errors
    for error in classes:
        assert issubclass(error, RigdriveError), error
        assert error is RigdriveError or issubclass(error, ValueError | RuntimeError), error


def test_the_base_is_the_same_class_everywhere() -> None:
    assert errors.RigdriveError is RigdriveError is drivefiles.RigdriveError
    assert issubclass(DriveFileError, RigdriveError)
    assert issubclass(ModelFileError, RigdriveError)
    assert errors.USER_ERRORS == (RigdriveError, OSError)


def test_a_rig_failure_is_a_runtime_error_not_bad_input() -> None:
    assert issubclass(errors.RigError, RuntimeError)
    assert not issubclass(errors.RigError, ValueError)
    for bad_input in (errors.InputError, errors.DriveLimitError, errors.SessionError,
                      DriveFileError, ModelFileError):
        assert issubclass(bad_input, ValueError)


def test_one_except_catches_a_model_file_a_drive_file_and_a_rig_error(tmp_path: Path) -> None:
    missing = tmp_path / "nothing.toml"
    with pytest.raises(RigdriveError, match="no such model file"):
        load_model(missing)
    damaged = tmp_path / "damaged.rsp"
    damaged.write_bytes(b"not an RPC III header")
    with pytest.raises(RigdriveError, match=r"damaged\.rsp"):
        drivefiles.read(damaged)
    from rigdrive.can import bus_config

    with pytest.raises(RigdriveError, match="interface"):
        bus_config("no-such-interface", "x")


def test_the_file_and_model_layers_import_nothing_of_rigdrive() -> None:
    code = ("import sys, drivefiles, rig_models; "
            "assert not [m for m in sys.modules if m.split('.')[0] == 'rigdrive'], 'rigdrive'")
    subprocess.run([sys.executable, "-c", code], check=True)
