"""Every verb against bad input: one line on stderr, exit code 2, and no file written or
changed anywhere in the workspace (issue 11's property).

A module-wide workspace holds good and bad inputs and sessions in several states; each
case runs one command in-process with the workspace as its working folder, and the
workspace (and the shared converged session) is compared file by file before and after.
Damaged RPC III files come from the same kind of header mutation as the format tests'
fuzzing, applied to a file the project writes itself (so it runs without ``../shared``).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
import tomllib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import drivefiles
from drivefiles import TimeHistory
from rig_models import ACCELERATION_CHANNELS, RigModel, model_from_dict
from rigdrive.iteration import IterationSettings
from rigdrive.rigs import SimulatedRig
from rigdrive.session import MANIFEST, Session

from .test_session_cli import assert_one_error_line

RunCli = Callable[[list[str]], tuple[int, str, str]]
MakeRig = Callable[[RigModel], SimulatedRig]
SHIPPED = Path(__file__).resolve().parents[2] / "rig_models" / "mid_size_tractor.toml"
AS_ROOT = hasattr(os, "geteuid") and os.geteuid() == 0

MODEL_EDITS = {
    "stroke_mm": ("stroke = 0.125", "stroke = 125.0"),
    "delay_100s": ("delay = 0.002", "delay = 100.0"),
    "rate_1e9": ("sample_rate = 1024.0", "sample_rate = 1e9"),
    "actuator_1e-6": ("natural_frequency = 35.0", "natural_frequency = 1e-6"),
    "mass_in_t": ("mass = 5200.0", "mass = 5.2"),
    "rate_512": ("sample_rate = 1024.0", "sample_rate = 512.0"),
}


def snapshot(*folders: Path) -> dict[str, str]:
    """Every file and folder: path -> sha256 of the content ("" for folders)."""
    return {str(p): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else ""
            for folder in folders for p in sorted(folder.rglob("*"))}


def edited_manifest(folder: Path, change: Callable[[dict[str, object]], None]) -> None:
    manifest = json.loads((folder / MANIFEST).read_text())
    change(manifest)
    (folder / MANIFEST).write_text(json.dumps(manifest))


@dataclass
class Workspace:
    root: Path
    converged: Path
    paths: dict[str, Path] = field(default_factory=dict)

    def __getitem__(self, name: str) -> str:
        return str(self.paths[name])


@pytest.fixture(scope="module")
def ws(tmp_path_factory: pytest.TempPathFactory, target: TimeHistory, nominal: RigModel,
       truth: RigModel, make_rig: MakeRig, converged_session_folder: Path) -> Workspace:
    root = tmp_path_factory.mktemp("bad_input")
    w = Workspace(root, converged_session_folder)
    p = w.paths
    p["target"] = drivefiles.write_csv(target, root / "target.csv")
    p["short"] = drivefiles.write_csv(target.with_values(target.values[:, :300]),
                                      root / "short.csv")
    p["two"] = drivefiles.write_csv(target.with_values(target.values[:, :2]), root / "two.csv")
    dead = np.array(target.values)
    dead[target.index("acc_z_RL")] = 0.3
    p["dead"] = drivefiles.write_csv(target.with_values(dead), root / "dead.csv")
    models = root / "models"
    models.mkdir()
    text = SHIPPED.read_text()
    for name, (old, new) in MODEL_EDITS.items():
        p[name] = models / f"{name}.toml"
        p[name].write_text(text.replace(old, new, 1))
    p["latin1"] = models / "latin1.toml"
    p["latin1"].write_bytes(text.replace("unballasted", "ungewichtet, schwer").replace(
        "schwer", "gro\u00df").encode("latin-1"))
    p["a_file"] = root / "a_file"
    p["a_file"].write_text("not a folder\n")
    p["adir"] = root / "adir"
    p["adir"].mkdir()

    # S: started, awaiting its first response; T: stepped once (iteration 1 awaits).
    p["S"] = root / "S"
    session = Session.create(p["S"], nominal, target,
                             IterationSettings(method="model", max_iterations=3))
    response = make_rig(truth).play(session.drive(0))
    p["r0"] = drivefiles.write_csv(response, root / "r0.csv")
    p["r0_short"] = drivefiles.write_csv(response.with_values(response.values[:, :-2048]),
                                         root / "r0_short.csv")
    p["r0_acc"] = drivefiles.write_csv(
        response.select(ACCELERATION_CHANNELS),
        root / "r0_acc.csv")
    p["T"] = root / "T"
    shutil.copytree(p["S"], p["T"])
    Session.open(p["T"]).step(response, iteration=0, source="r0.csv")
    p["drive"] = p["S"] / "iter_000" / "drive.drv"

    damages: dict[str, Callable[[dict[str, object]], None]] = {
        "iterations_text": lambda m: m.update(iterations="abc"),
        "iterations_empty": lambda m: m.update(iterations=[]),
        "best_99": lambda m: m.update(best_iteration=99),
        "best_unmeasured": lambda m: m.update(best_iteration=1),
        "outside": lambda m: m["files"].update({"../outside.drv": "0" * 64}),
        "model_raised": lambda m: m["model"]["data"]["rig"].update(max_velocity=2.0),  # type: ignore[index]
    }
    for name, change in damages.items():
        p[name] = root / f"damaged_{name}"
        shutil.copytree(p["T"], p[name])
        edited_manifest(p[name], change)
    p["infinity"] = root / "damaged_infinity"
    shutil.copytree(p["T"], p["infinity"])
    manifest = p["infinity"] / MANIFEST
    manifest.write_text(manifest.read_text().replace('"rms_tolerance": 0.05',
                                                     '"rms_tolerance": Infinity'))
    # A drive edited to six times its size, its checksum updated: only the limits tell.
    p["loud"] = root / "loud"
    shutil.copytree(p["T"], p["loud"])
    loud_drive = Session.open(p["loud"]).drive(0)
    drivefiles.write_rpc3(loud_drive.with_values(6 * loud_drive.values),
                          p["loud"] / "iter_000" / "drive.drv", floating_point=True,
                          time_type="DRIVE", full_scale=1.0)
    edited_manifest(p["loud"], lambda m: m["files"].update(  # type: ignore[attr-defined]
        {"iter_000/drive.drv": hashlib.sha256(
            (p["loud"] / "iter_000" / "drive.drv").read_bytes()).hexdigest()}))
    # A folder the user keeps a target in, under the name the session would write.
    p["userdir"] = root / "userdir"
    p["userdir"].mkdir()
    p["user_target"] = drivefiles.write_rpc3(target, p["userdir"] / "target.rsp")
    # DELTA_T = 1e300 in a file the project wrote.
    p["dt"] = root / "dt.rsp"
    p["dt"].write_bytes(_with_header_value(p["user_target"].read_bytes(), "DELTA_T", "1e300"))
    p["readonly"] = root / "readonly"
    p["readonly"].mkdir()
    return w


@pytest.fixture(autouse=True)
def _workspace_unchanged(request: pytest.FixtureRequest) -> Iterator[None]:
    """Run each case in the workspace folder, and restore the read-only folder's mode."""
    if "ws" not in request.fixturenames:
        yield
        return
    w: Workspace = request.getfixturevalue("ws")
    previous = Path.cwd()
    os.chdir(w.root)
    try:
        yield
    finally:
        os.chdir(previous)
        w.paths["readonly"].chmod(0o755)


def _with_header_value(raw: bytes, key: str, value: str) -> bytes:
    data = bytearray(raw)
    n_params = int(data[2 * 128 + 32:3 * 128].rstrip(b"\0"))
    for record in range(n_params):
        start = record * 128
        if data[start:start + 32].rstrip(b"\0").decode("latin-1") == key:
            data[start + 32:start + 128] = value.encode("latin-1").ljust(96, b"\0")
            return bytes(data)
    raise AssertionError(f"no {key} in the header")


STREAM = ["--interface", "virtual", "--channel", "bad-input"]


@dataclass(frozen=True)
class Case:
    name: str
    args: Callable[[Workspace], list[str]]
    fragment: str
    locked: str | None = None  # hold this session's lock while the command runs
    readonly: bool = False  # needs a folder that refuses writes (not as root)


def start_case(name: str, extra: list[str], fragment: str) -> Case:
    """``session start NEW`` on the good target with ``extra`` options."""
    return Case(f"start {name}", lambda w: ["session", "start", "NEW", "--model",
                                            "mid_size_tractor", "--target", w["target"], *extra],
                fragment)


CASES = [
    # model info
    Case("model latin-1", lambda w: ["model", "info", w["latin1"]], "not UTF-8 text"),
    Case("model stroke in mm", lambda w: ["model", "info", w["stroke_mm"]], "'rig.stroke'"),
    Case("model delay 100 s", lambda w: ["model", "info", w["delay_100s"]],
         "'rig.actuator.delay'"),
    Case("model 1 GHz", lambda w: ["model", "info", w["rate_1e9"]], "'rig.sample_rate'"),
    Case("model actuator 1e-6 Hz", lambda w: ["model", "info", w["actuator_1e-6"]],
         "'rig.actuator.natural_frequency'"),
    Case("model mass in t", lambda w: ["model", "info", w["mass_in_t"]], "'chassis.mass'"),
    Case("model a folder", lambda w: ["model", "info", w["adir"]], "cannot read the model"),
    # invert
    Case("invert X -o X", lambda w: ["invert", w["target"], "--model", "mid_size_tractor",
                                     "-o", w["target"]], "would overwrite the input"),
    Case("invert 2 samples", lambda w: ["invert", w["two"], "--model", "mid_size_tractor",
                                        "-o", "d.csv"], "needs at least"),
    Case("invert 0.3 s", lambda w: ["invert", w["short"], "--model", "mid_size_tractor",
                                    "-o", "d.csv"], "needs at least"),
    Case("invert taper nan", lambda w: ["invert", w["target"], "--model", "mid_size_tractor",
                                        "-o", "d.csv", "--taper", "nan"], "taper"),
    Case("invert band over Nyquist", lambda w: [
        "invert", w["target"], "--model", "mid_size_tractor", "-o", "d.csv", "--band", "0.5",
        "600"], "Nyquist"),
    Case("invert .xyz", lambda w: ["invert", w["target"], "--model", "mid_size_tractor",
                                   "-o", "d.xyz"], "'.xyz'"),
    Case("invert parent a file", lambda w: [
        "invert", w["target"], "--model", "mid_size_tractor", "-o",
        str(w.paths["a_file"] / "d.csv")], "is a file, not a folder"),
    Case("invert into a session", lambda w: [
        "invert", w["target"], "--model", "mid_size_tractor", "-o",
        str(w.paths["S"] / "iter_000" / "drive.drv")], "session folder"),
    Case("invert DELTA_T 1e300", lambda w: ["invert", w["dt"], "--model", "mid_size_tractor",
                                            "-o", "d.csv"], "not a sample rate"),
    Case("invert stroke in mm", lambda w: ["invert", w["target"], "--model", w["stroke_mm"],
                                           "-o", "d.drv"], "'rig.stroke'"),
    Case("invert 1 GHz", lambda w: ["invert", w["target"], "--model", w["rate_1e9"],
                                    "-o", "d.drv"], "'rig.sample_rate'"),
    Case("invert latin-1", lambda w: ["invert", w["target"], "--model", w["latin1"],
                                      "-o", "d.drv"], "not UTF-8"),
    Case("invert read-only folder", lambda w: [
        "invert", w["target"], "--model", "mid_size_tractor", "-o",
        str(w.paths["readonly"] / "d.csv")], "no permission", readonly=True),
    # info, convert
    Case("info missing", lambda w: ["info", "missing.rsp"], "missing.rsp"),
    Case("info a folder", lambda w: ["info", w["adir"]], "adir"),
    Case("convert missing", lambda w: ["convert", "missing.csv", "out.rsp"], "missing.csv"),
    Case("convert .xyz", lambda w: ["convert", w["target"], "out.xyz"], "'.xyz'"),
    Case("convert X X", lambda w: ["convert", w["target"], w["target"]],
         "would overwrite the input"),
    Case("convert a drive over itself", lambda w: ["convert", w["drive"], w["drive"]],
         "would overwrite the input"),
    Case("convert into a session", lambda w: ["convert", w["target"],
                                              str(w.paths["S"] / "copy.csv")], "session folder"),
    # edit, profile
    Case("edit X -o X", lambda w: ["edit", w["target"], "-o", w["target"]],
         "would overwrite the input"),
    Case("edit into a session", lambda w: ["edit", w["target"], "-o",
                                           str(w.paths["S"] / "short.csv")], "session folder"),
    Case("profile into a session", lambda w: [
        "profile", w["target"], "--model", "mid_size_tractor", "--speed", "7.5", "-o",
        str(w.paths["S"] / "road.csv")], "session folder"),
    # session start
    *[start_case(name, extra, fragment) for name, extra, fragment in [
        ("slope 0", ["--slope", "0"], "basquin_slope"),
        ("taper nan", ["--taper", "nan"], "taper"),
        ("taper half the target", ["--taper", "10"], "needs at least"),
        ("max-iter 0", ["--max-iter", "0"], "--max-iter"),
        ("gain 2", ["--gain", "2"], "gain"),
        ("band over Nyquist", ["--band", "0.5", "600"], "Nyquist"),
        ("damage band", ["--damage-band", "1.1", "1.3"], "damage_band"),
    ]],
    Case("start 0.3 s target", lambda w: ["session", "start", "NEW", "--model",
                                          "mid_size_tractor", "--target", w["short"]],
         "needs at least"),
    Case("start dead channel", lambda w: ["session", "start", "NEW", "--model",
                                          "mid_size_tractor", "--target", w["dead"]],
         "acc_z_RL"),
    Case("start implausible model", lambda w: ["session", "start", "NEW", "--model",
                                               w["delay_100s"], "--target", w["target"]],
         "'rig.actuator.delay'"),
    Case("start over a session", lambda w: ["session", "start", w["S"], "--model",
                                            "mid_size_tractor", "--target", w["target"]],
         "exists already"),
    Case("start over its own target", lambda w: [
        "session", "start", w["userdir"], "--model", "mid_size_tractor", "--target",
        w["user_target"]], "would write over this input"),
    Case("start in a file", lambda w: ["session", "start", w["a_file"], "--model",
                                       "mid_size_tractor", "--target", w["target"]],
         "is a file"),
    Case("start from a response as first drive", lambda w: [
        "session", "start", "NEW", "--model", "mid_size_tractor", "--target", w["target"],
        "--first-drive", w["r0"]], "missing channels drive_FL"),
    Case("start from a missing first drive", lambda w: [
        "session", "start", "NEW", "--model", "mid_size_tractor", "--target", w["target"],
        "--first-drive", "missing.drv"], "missing.drv"),
    # session step
    Case("step missing response", lambda w: ["session", "step", w["S"], "--response",
                                             "missing.csv"], "missing.csv"),
    Case("step the target", lambda w: ["session", "step", w["S"], "--response", w["target"]],
         "the target's"),
    Case("step short response", lambda w: ["session", "step", w["S"], "--response",
                                           w["r0_short"]], "samples"),
    Case("step wrong iteration", lambda w: ["session", "step", w["S"], "--response", w["r0"],
                                            "--iteration", "5"], "iteration 5"),
    Case("step the previous response", lambda w: ["session", "step", w["T"], "--response",
                                                  w["r0"]], "another drive"),
    Case("step it without its pans", lambda w: ["session", "step", w["T"], "--response",
                                                w["r0_acc"]], "iteration 0 again"),
    Case("step a stopped session", lambda w: ["session", "step", str(w.converged),
                                              "--response", w["r0"]], "the session has"),
    Case("step while another writes", lambda w: ["session", "step", w["S"], "--response",
                                                 w["r0"]], "being written by pid", locked="S"),
    Case("step a damaged session", lambda w: ["session", "step", w["iterations_text"],
                                              "--response", w["r0"]], "'iterations'"),
    Case("step not a session", lambda w: ["session", "step", w["adir"], "--response",
                                          w["r0"]], "not a session"),
    # session run
    Case("run seed -1", lambda w: ["session", "run", w["S"], "--seed", "-1", "--max-iter",
                                   "5"], "--seed"),
    Case("run max-iter below the runs", lambda w: ["session", "run", w["T"], "--max-iter",
                                                   "1"], "must exceed"),
    Case("run can without interface", lambda w: ["session", "run", w["S"], "--rig", "can",
                                                 "--max-iter", "5"], "--interface"),
    Case("run sim with can options", lambda w: ["session", "run", w["S"], "--interface",
                                                "virtual"], "--rig can only"),
    Case("run implausible sim model", lambda w: ["session", "run", w["S"], "--sim-model",
                                                 w["stroke_mm"]], "'rig.stroke'"),
    Case("run sim model at 512 Hz", lambda w: ["session", "run", w["S"], "--sim-model",
                                               w["rate_512"]], "512 Hz"),
    Case("run a stopped session", lambda w: ["session", "run", str(w.converged)],
         "the session has"),
    Case("run while another writes", lambda w: ["session", "run", w["S"]],
         "being written by pid", locked="S"),
    # session status
    Case("status iterations text", lambda w: ["session", "status", w["iterations_text"]],
         "'iterations' must be a non-empty list"),
    Case("status iterations empty", lambda w: ["session", "status", w["iterations_empty"]],
         "'iterations' must be a non-empty list"),
    Case("status best 99", lambda w: ["session", "status", w["best_99"]],
         "'best_iteration' is 99"),
    Case("status Infinity", lambda w: ["session", "status", w["infinity"]], "Infinity"),
    Case("status model raised", lambda w: ["session", "status", w["model_raised"]],
         "not the one the session started with"),
    Case("status path outside", lambda w: ["session", "status", w["outside"]],
         "outside the session folder"),
    Case("status a file", lambda w: ["session", "status", w["a_file"]], "a_file"),
    # session export
    Case("export into its session", lambda w: ["session", "export", w["T"], "-o",
                                               str(w.paths["T"] / "target.csv")],
         "session folder"),
    Case("export into another session", lambda w: ["session", "export", w["T"], "-o",
                                                   str(w.paths["S"] / "best.drv")],
         "session folder"),
    Case("export .xyz", lambda w: ["session", "export", w["T"], "-o", "best.xyz"], "'.xyz'"),
    Case("export an edited drive", lambda w: ["session", "export", w["loud"], "-o",
                                              "best.drv"], "exceeds the limits"),
    Case("export best unmeasured", lambda w: ["session", "export", w["best_unmeasured"],
                                              "-o", "best.drv"], "no measured iteration"),
    Case("export parent a file", lambda w: ["session", "export", w["T"], "-o",
                                            str(w.paths["a_file"] / "b.drv")], "is a file"),
    # report, view
    Case("report into the session", lambda w: ["report", w["T"], "-o",
                                               str(w.paths["T"] / "report.html")],
         "session folder"),
    Case("report a damaged session", lambda w: ["report", w["best_99"], "-o", "r.html"],
         "'best_iteration' is 99"),
    Case("report parent a file", lambda w: ["report", w["T"], "-o",
                                            str(w.paths["a_file"] / "r.html")], "is a file"),
    Case("report read-only folder", lambda w: ["report", w["T"], "-o",
                                               str(w.paths["readonly"] / "r.html")],
         "no permission", readonly=True),
    Case("view a damaged session", lambda w: ["view", w["iterations_empty"]], "'iterations'"),
    Case("view screenshot into the session", lambda w: [
        "view", w["T"], "--screenshot", str(w.paths["T"] / "shot.png")], "session folder"),
    Case("view size 0", lambda w: ["view", w["T"], "--size", "0", "0"], "--size"),
    # stream, simrig
    Case("stream record .xyz", lambda w: ["stream", w["drive"], "--model", "mid_size_tractor",
                                          *STREAM, "--record", "x.xyz"], "'.xyz'"),
    Case("stream log .xyz", lambda w: ["stream", w["drive"], "--model", "mid_size_tractor",
                                       *STREAM, "--log", "x.xyz"], "--log"),
    Case("stream seed -1", lambda w: ["stream", w["drive"], "--model", "mid_size_tractor",
                                      *STREAM, "--seed", "-1"], "--seed"),
    Case("stream record over the drive", lambda w: [
        "stream", w["drive"], "--model", "mid_size_tractor", *STREAM, "--record", w["drive"]],
        "would overwrite the input"),
    Case("stream record parent a file", lambda w: [
        "stream", w["drive"], "--model", "mid_size_tractor", *STREAM, "--record",
        str(w.paths["a_file"] / "r.csv")], "is a file"),
    Case("stream implausible model", lambda w: ["stream", w["drive"], "--model",
                                                w["delay_100s"], *STREAM], "'rig.actuator"),
    Case("stream record read-only", lambda w: [
        "stream", w["drive"], "--model", "mid_size_tractor", *STREAM, "--record",
        str(w.paths["readonly"] / "r.csv")], "no permission", readonly=True),
    Case("simrig implausible model", lambda w: ["simrig", "--model", w["rate_1e9"], *STREAM],
         "'rig.sample_rate'"),
    Case("simrig seed -1", lambda w: ["simrig", "--model", "mid_size_tractor", *STREAM,
                                      "--seed", "-1"], "--seed"),
    # demo
    Case("demo 0.3 s", lambda w: ["demo", "--out", "demo", "--duration", "0.3"], "--duration"),
    Case("demo max-iter 0", lambda w: ["demo", "--out", "demo", "--max-iter", "0"],
         "--max-iter"),
    Case("demo into a folder it did not write", lambda w: ["demo", "--out", w["userdir"],
                                                           "--duration", "6"],
         "not written by the demo"),
    # the command line itself
    Case("unknown verb", lambda w: ["frobnicate"], "No such command"),
    Case("missing argument", lambda w: ["session", "start"], "Missing argument"),
]


@pytest.mark.parametrize("case", CASES, ids=[case.name for case in CASES])
def test_bad_input_is_one_line_exit_2_and_writes_nothing(ws: Workspace, run_cli: RunCli,
                                                         case: Case) -> None:
    if case.readonly:
        if AS_ROOT:
            pytest.skip("root writes into read-only folders")
        ws.paths["readonly"].chmod(0o555)
    args = case.args(ws)
    before = snapshot(ws.root, ws.converged)
    if case.locked is not None:
        with Session.open_for_writing(ws.paths[case.locked]):
            code, out, err = run_cli(args)
    else:
        code, out, err = run_cli(args)
    assert_one_error_line(code, err, case.fragment)
    assert snapshot(ws.root, ws.converged) == before, f"{case.name} changed the workspace"
    assert out == "", out


def test_a_permission_error_while_writing_is_one_line(ws: Workspace, run_cli: RunCli,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """What the system refuses at write time (here simulated, as root writes anywhere)."""
    import rigdrive.report

    def refused(session: object, path: Path) -> Path:
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr(rigdrive.report, "write_report", refused)
    code, _, err = run_cli(["report", ws["T"], "-o", "r.html"])
    assert_one_error_line(code, err, "r.html: Permission denied")


def test_the_workspace_commands_work_with_good_input(ws: Workspace, run_cli: RunCli) -> None:
    """The cases fail for the reason they name: the same commands with the bad part taken
    out succeed."""
    code, _, err = run_cli(["model", "info", "mid_size_tractor"])
    assert code == 0, err
    code, _, err = run_cli(["invert", ws["target"], "--model", "mid_size_tractor",
                            "-o", "good.drv"])
    assert code == 0, err
    code, _, err = run_cli(["session", "status", ws["T"]])
    assert code == 0, err
    code, _, err = run_cli(["session", "export", ws["T"], "-o", "good_best.drv"])
    assert code == 0, err
    for name in ("good.drv", "good_best.drv"):
        (ws.root / name).unlink()


# -- fuzzed files ---------------------------------------------------------------------------

# The format tests' header values, without the counts that would make the reader allocate
# without bound before it checks them against the file size (issue 11 item 5, fixed in the
# readers separately): a count is kept below a million here.
HEADER_VALUES = st.one_of(
    st.sampled_from(["", "0", "-1", "1", "2", "3", "1e400", "nan", "inf", "-inf", "1.5",
                     "1024", "2048", "7", "abc", "3.906250E-003", "1e300", "1e-300",
                     "BINARY_IEEE_BIG_END", "FLOATING_POINT", "SHORT_INTEGER", "ASCII", "0.0",
                     "mm", "g", "N", "acc_z_FL", "DRIVE"]),
    st.text(alphabet=st.characters(min_codepoint=1, max_codepoint=255), max_size=96),
).filter(  # isdecimal, not isdigit: "²" is a digit that int() does not read
    lambda text: not (text.strip().isdecimal() and int(text.strip()) > 1_000_000))


@pytest.fixture(scope="module")
def fuzz_source(tmp_path_factory: pytest.TempPathFactory, target: TimeHistory) -> Path:
    eight_seconds = target.with_values(target.values[:, :round(8 * target.fs)])
    return drivefiles.write_rpc3(eight_seconds, tmp_path_factory.mktemp("fuzz") / "field.rsp")


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.data())
def test_fuzzed_rpc3_files_give_success_or_one_line_and_nothing_written(
        fuzz_source: Path, run_cli: RunCli, tmp_path: Path, data: st.DataObject) -> None:
    raw = bytearray(fuzz_source.read_bytes())
    n_params = int(raw[2 * 128 + 32:3 * 128].rstrip(b"\0"))
    for _ in range(data.draw(st.integers(1, 3))):
        record = data.draw(st.integers(0, n_params - 1)) * 128
        raw[record + 32:record + 128] = data.draw(HEADER_VALUES).encode("latin-1")[:96].ljust(
            96, b"\0")
    work = Path(tempfile.mkdtemp(prefix="example_", dir=tmp_path))  # one per example
    mutated = work / "mutated.rsp"
    mutated.write_bytes(bytes(raw))
    for args in (["info", str(mutated)],
                 ["invert", str(mutated), "--model", "mid_size_tractor",
                  "-o", str(work / "drive.drv")],
                 ["session", "start", str(work / "session"), "--model", "mid_size_tractor",
                  "--target", str(mutated), "--max-iter", "2"]):
        before = snapshot(work)
        code, _, err = run_cli(args)
        if code != 0:
            assert_one_error_line(code, err, "")
            assert snapshot(work) == before, f"{args[0]} failed and changed the folder"
    shutil.rmtree(work)


def test_the_fuzz_source_itself_is_accepted(fuzz_source: Path, run_cli: RunCli) -> None:
    code, _, err = run_cli(["info", str(fuzz_source)])
    assert code == 0, err
    # The models the cases edit load unedited: the edits are what makes them bad.
    model_from_dict(tomllib.loads(SHIPPED.read_text()), "shipped")


# -- a measured response is never thrown away -----------------------------------------------

def test_a_stream_whose_record_cannot_be_written_keeps_the_response(
        run_cli: RunCli, nominal: RigModel, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    import tempfile

    fs = nominal.rig.sample_rate
    t = np.arange(round(0.5 * fs)) / fs
    values = 0.002 * np.sin(2 * np.pi * 3 * t) * np.sin(np.pi * t / t[-1]) ** 2
    drive = drivefiles.write_csv(
        TimeHistory(np.tile(values, (4, 1)), fs, ("drive_FL", "drive_FR", "drive_RL",
                                                  "drive_RR"), ("m",) * 4),
        tmp_path / "drive.csv")
    kept_in = tmp_path / "tmp"
    kept_in.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(kept_in))

    def full_disk(history: TimeHistory, path: Path, **options: object) -> Path:
        raise OSError(28, "No space left on device", str(path))

    monkeypatch.setattr(drivefiles, "write", full_disk)
    code, _, err = run_cli(["stream", str(drive), "--model", "mid_size_tractor",
                            "--interface", "virtual", "--channel", "bad-input-record",
                            "--record", str(tmp_path / "response.csv"), "--seed", "1"])
    assert code == 2 and "Traceback" not in err
    assert err.rstrip().splitlines()[-1].startswith(
        f"rigdrive: error: --record: the response could not be written ({tmp_path}/response.csv:"
        " No space left on device); it is kept in ")
    (kept,) = kept_in.iterdir()
    response = drivefiles.read(kept)
    assert response.n_samples == round(0.5 * fs) and "acc_z_FL" in response.names
    assert not (tmp_path / "response.csv").exists()
