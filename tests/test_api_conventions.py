"""The public face of drivefiles, rig_models and rigdrive, and the conventions a test enforces.

Like python-control's ``docstrings_test.py``: every public function and method documents
every parameter in a numpydoc ``Parameters`` section (and documents none it does not have);
every core module says what is public in ``__all__``; library code raises the project's
errors, never a bare ``ValueError``; ``import rigdrive`` hands out the names a script needs
without importing them up front.
"""

from __future__ import annotations

import ast
import importlib
import inspect
import pkgutil
import re
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

import drivefiles
import rig_models
import rigdrive

PACKAGES = (drivefiles, rig_models, rigdrive)
ROOT = Path(__file__).resolve().parents[1]


#: Modules that must say in ``__all__`` what is public (the packages' namespaces and the
#: modules users import from).
CORE_MODULES = (
    "drivefiles", "rig_models", "rigdrive", "rigdrive.backends", "rigdrive.can",
    "rigdrive.demo", "rigdrive.editing", "rigdrive.errors", "rigdrive.fieldpath",
    "rigdrive.frf", "rigdrive.guards", "rigdrive.gui", "rigdrive.inverse", "rigdrive.iteration",
    "rigdrive.learning", "rigdrive.metrics", "rigdrive.preprocess", "rigdrive.report",
    "rigdrive.retarget", "rigdrive.rigs", "rigdrive.session", "rigdrive.tracks",
)


def _modules() -> Iterator[ModuleType]:
    """Every importable module of the three packages (the GUI's too; ``__main__`` runs the
    CLI when imported and is left out)."""
    for package in PACKAGES:
        yield package
        for info in pkgutil.walk_packages(package.__path__, package.__name__ + "."):
            if not info.name.endswith(".__main__"):
                yield importlib.import_module(info.name)


def _is_public_module(name: str) -> bool:
    return not any(part.startswith("_") for part in name.split("."))


def _public_names(module: ModuleType) -> list[str]:
    """``__all__``, or else the names the module defines without a leading underscore."""
    if hasattr(module, "__all__"):
        return list(module.__all__)
    return [name for name, value in vars(module).items() if not name.startswith("_")
            and getattr(value, "__module__", None) == module.__name__]


def _ours(value: Any) -> bool:
    module = getattr(value, "__module__", None) or ""
    return module.split(".")[0] in {p.__name__ for p in PACKAGES}


def _overrides_a_foreign_method(cls: type, attribute: str) -> bool:
    """Whether ``cls.attribute`` overrides a method of a base from another library (a Qt
    event handler, a click hook): its parameters are documented there."""
    return any(attribute in vars(base) and not _ours(base) for base in cls.__mro__[1:]
               if base is not object)


def _public_callables() -> dict[str, Callable[..., Any]]:
    """``qualified name -> function`` of every public function and method, and every
    hand-written ``__init__`` (documented, numpydoc's way, in its class's docstring)."""
    found: dict[str, Callable[..., Any]] = {}
    for module in _modules():
        if not _is_public_module(module.__name__):
            continue
        for name in _public_names(module):
            value = getattr(module, name)
            if inspect.isfunction(value) and _ours(value):
                found[f"{value.__module__}.{value.__qualname__}"] = value
            elif inspect.isclass(value) and _ours(value):
                for attribute, member in vars(value).items():
                    function = member.__func__ if isinstance(member, staticmethod | classmethod) \
                        else member
                    if not inspect.isfunction(function):
                        continue
                    generated = function.__code__.co_filename.startswith("<")  # dataclasses
                    if (attribute == "__init__" and not generated) or (
                            not attribute.startswith("_")
                            and not _overrides_a_foreign_method(value, attribute)):
                        found[f"{value.__module__}.{value.__qualname__}.{attribute}"] = function
    return found


_HEADER = re.compile(r"^(?P<indent>\s*)(?P<title>[A-Z][A-Za-z ]+)\n(?P=indent)-{3,}\s*$", re.M)


def _documented_parameters(docstring: str) -> set[str]:
    """Names in the docstring's numpydoc ``Parameters`` section (``a, b : type`` lines)."""
    text = inspect.cleandoc(docstring)
    headers = list(_HEADER.finditer(text))
    names: set[str] = set()
    ends = [h.start() for h in headers[1:]] + [len(text)] if headers else []
    for header, end in zip(headers, ends, strict=True):
        if header.group("title").strip() not in ("Parameters", "Other Parameters"):
            continue
        body = text[header.end():end]
        for line in body.splitlines():
            if line.strip() and not line.startswith((" ", "\t")):
                names.update(part.strip().lstrip("*")
                             for part in line.split(" : ")[0].split(","))
    return names


def _signature_parameters(function: Callable[..., Any]) -> set[str]:
    parameters = list(inspect.signature(function).parameters.values())
    if parameters and parameters[0].name in ("self", "cls"):
        parameters = parameters[1:]
    return {p.name for p in parameters}


def _docstring_of(qualified: str, function: Callable[..., Any]) -> str:
    if qualified.endswith(".__init__"):
        owner = qualified.removesuffix(".__init__")
        module_name, _, class_path = owner.rpartition(".")
        while module_name not in sys.modules:  # nested: the class path grows leftwards
            module_name, _, outer = module_name.rpartition(".")
            class_path = f"{outer}.{class_path}"
        cls: Any = sys.modules[module_name]
        for part in class_path.split("."):
            cls = getattr(cls, part)
        return cls.__doc__ or ""
    # An override without a docstring of its own is documented by the method it overrides.
    return inspect.getdoc(function) or ""


def test_the_walk_finds_the_public_api() -> None:
    found = _public_callables()
    assert len(found) > 150
    for known in ("drivefiles._csv.write_csv", "rig_models._schema.scale_parameters",
                  "rigdrive.inverse.Inverter.__init__", "rigdrive.session.Session.export",
                  "rigdrive.rigs._simulated.SimulatedRig.advance"):
        assert known in found, known


def test_every_public_parameter_is_documented_and_no_other() -> None:
    problems = []
    for qualified, function in sorted(_public_callables().items()):
        wanted = _signature_parameters(function)
        if not wanted:
            continue
        documented = _documented_parameters(_docstring_of(qualified, function))
        missing, unknown = sorted(wanted - documented), sorted(documented - wanted)
        if missing:
            problems.append(f"{qualified}: undocumented {', '.join(missing)}")
        if unknown:
            problems.append(f"{qualified}: documents {', '.join(unknown)}, not a parameter")
    assert not problems, f"{len(problems)} problems:\n" + "\n".join(problems)


def test_the_parser_reads_numpydoc_parameters() -> None:
    def example(a: int, b: int, *rest: int, c: int = 0, **options: int) -> None:
        """Summary.

        Parameters
        ----------
        a, b : int
            Two.
        *rest
            More.
        c
            Keyword: a line that mentions d : not a parameter.
        **options
            Others.

        Returns
        -------
        None
        """

    assert _documented_parameters(example.__doc__ or "") == {"a", "b", "rest", "c", "options"}
    assert _signature_parameters(example) == {"a", "b", "rest", "c", "options"}


@pytest.mark.parametrize("name", CORE_MODULES)
def test_core_modules_say_what_is_public(name: str) -> None:
    module = importlib.import_module(name)
    assert hasattr(module, "__all__"), f"{name} has no __all__"
    missing = [n for n in module.__all__ if not hasattr(module, n)]
    assert not missing, f"{name}.__all__ names what it lacks: {missing}"
    assert len(set(module.__all__)) == len(module.__all__), f"{name}.__all__ repeats a name"
    defined = [n for n, v in vars(module).items() if not n.startswith("_")
               and (inspect.isfunction(v) or inspect.isclass(v))
               and v.__module__ == name]
    left_out = sorted(set(defined) - set(module.__all__))
    assert not left_out, f"{name} defines public {left_out} outside __all__"


def test_the_top_level_hands_out_what_a_script_needs_without_importing_it() -> None:
    code = ("import sys, rigdrive; heavy = [m for m in ('scipy', 'pandas', 'numba', 'control', "
            "'rigdrive.session', 'drivefiles') if m in sys.modules]; assert not heavy, heavy")
    subprocess.run([sys.executable, "-c", code], check=True)
    from drivefiles import TimeHistory, read, write
    from rig_models import load_model
    from rigdrive.inverse import Inverter, invert
    from rigdrive.rigs import SimulatedRig
    from rigdrive.session import Session

    expected = {"load_model": load_model, "Inverter": Inverter, "invert": invert,
                "Session": Session, "SimulatedRig": SimulatedRig, "read": read,
                "write": write, "TimeHistory": TimeHistory}
    for name, value in expected.items():
        assert getattr(rigdrive, name) is value
        assert name in rigdrive.__all__ and name in dir(rigdrive)
    with pytest.raises(AttributeError, match="no attribute 'Drive'"):
        rigdrive.Drive  # noqa: B018


def _raised_builtins(path: Path) -> list[str]:
    """``file:line`` of every ``raise ValueError(...)`` (or bare ``raise ValueError``)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    hits = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Raise) and node.exc is not None:
            raised = node.exc.func if isinstance(node.exc, ast.Call) else node.exc
            if isinstance(raised, ast.Name) and raised.id == "ValueError":
                hits.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    return hits


def test_library_code_raises_the_projects_errors_not_a_bare_value_error() -> None:
    sources = [p for package in PACKAGES for p in Path(package.__path__[0]).rglob("*.py")]
    assert len(sources) > 40
    hits = [hit for path in sources for hit in _raised_builtins(path)]
    assert not hits, f"raise ValueError in library code: {hits}"
