"""``rigdrive model info`` through the real entry point."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from rig_models import GRAVITY, WHEELS, load_model, rig_modes, static_wheel_loads

from .test_session_cli import assert_one_error_line

RunCli = Callable[[list[str]], tuple[int, str, str]]
SHIPPED = Path(__file__).resolve().parents[2] / "rig_models" / "mid_size_tractor.toml"


@pytest.mark.parametrize("name", ["mid_size_tractor", "mid_size_tractor_front_ballast"])
def test_model_info_prints_static_loads_that_carry_the_weight_and_the_modes(
        run_cli: RunCli, name: str) -> None:
    code, out, err = run_cli(["model", "info", name])
    assert code == 0, err
    model = load_model(name)
    assert f"total mass {model.total_mass:.0f} kg" in out
    rows = {line.split()[0]: line.split() for line in out.splitlines() if line.split()
            and line.split()[0] in WHEELS}
    assert sorted(rows) == sorted(WHEELS)
    printed = {w: float(rows[w][1]) for w in WHEELS}
    expected = static_wheel_loads(model)
    for wheel in WHEELS:
        assert printed[wheel] == pytest.approx(expected[wheel] / 1e3, abs=0.006)
    assert sum(printed.values()) == pytest.approx(model.total_mass * GRAVITY / 1e3, abs=0.03)
    shares = [float(rows[w][2]) for w in WHEELS]
    assert sum(shares) == pytest.approx(100.0, abs=0.2)
    for mode in rig_modes(model):
        assert any(line.startswith(mode.name) and f"{mode.frequency:.2f}" in line
                   and f"{100 * mode.damping_ratio:.1f}" in line for line in out.splitlines()), \
            f"mode {mode.name} at {mode.frequency:.2f} Hz missing"
    assert "stroke +-125 mm" in out and "lateral bars: FL" in out


def test_model_info_on_a_file_with_an_unknown_key_exits_2_naming_it(
        run_cli: RunCli, tmp_path: Path) -> None:
    path = tmp_path / "tractor.toml"
    path.write_text(SHIPPED.read_text().replace("mass = 5200.0", "mass = 5200.0\nmas = 1.0"))
    code, out, err = run_cli(["model", "info", str(path)])
    assert_one_error_line(code, err, str(path), "'chassis.mas'")
    assert out == ""


def test_model_info_on_a_missing_model_names_the_shipped_ones(run_cli: RunCli) -> None:
    code, _, err = run_cli(["model", "info", "no_such_tractor"])
    assert_one_error_line(code, err, "no_such_tractor", "mid_size_tractor_front_ballast")
