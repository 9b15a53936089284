"""Fatigue editing: damage kept (counted independently), time kept, smooth time-correlated
joins, the summary beside the short target, limits, and the targets left as they are."""

from __future__ import annotations

import itertools
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import rainflow
from scipy import signal

import drivefiles
from drivefiles import TimeHistory
from rig_models import CONTROL_CHANNELS, RigModel, load_model
from rigdrive.editing import (
    EditError,
    EditResult,
    EditSettings,
    EditSummaryError,
    blend_weights,
    edit_target,
    intervals_path,
    load_edit_summary,
    summary_path,
    write_edited,
)
from rigdrive.errors import DriveLimitError, InputError
from rigdrive.metrics import band_limit, pseudo_damage, pseudo_damage_by_window

BELGIAN_BLOCK = "kevin0jung_acc_Belgium_road_half_20Kph_Pass02_DATA7.rsp"

FS = 1024.0
#: Rough stretches of the synthetic target (s); the rest is smooth road at 8 % of the level.
ROUGH = ((10.0, 22.0), (40.0, 47.0), (70.0, 85.0), (100.0, 104.0))


def rainflow_damage(values: np.ndarray, slope: float = 5.0) -> np.ndarray:
    """Pseudo-damage per row by the independent ``rainflow`` package (half cycles 0.5)."""
    return np.array([sum(count * rng**slope for rng, count in rainflow.count_cycles(row))
                     for row in np.atleast_2d(values)])


def quiet_stretches_target(duration: float = 120.0, seed: int = 3,
                           heave_hz: float | None = None,
                           smooth_level: float = 0.08) -> TimeHistory:
    """Four hub accelerations (m/s^2): rough road in ROUGH, smooth road elsewhere (at
    ``smooth_level`` of the rough), and body motion all along: random at 0.6-2.5 Hz and
    independent per wheel, or a heave of constant amplitude at ``heave_hz`` (each wheel its
    own share of it)."""
    rng = np.random.default_rng(seed)
    n = round(duration * FS)
    road_filter = signal.butter(2, [2.0, 30.0], btype="bandpass", fs=FS, output="sos")
    road = signal.sosfilt(road_filter, rng.standard_normal((4, n)), axis=-1)
    if heave_hz is None:
        body_filter = signal.butter(2, [0.6, 2.5], btype="bandpass", fs=FS, output="sos")
        body = signal.sosfilt(body_filter, rng.standard_normal((4, n)), axis=-1)
    else:
        heave = np.sin(2 * np.pi * heave_hz * np.arange(n) / FS)
        body = rng.uniform(0.5, 1.5, (4, 1)) * heave
    level = np.full(n, smooth_level)
    for start, stop in ROUGH:
        level[round(start * FS):round(stop * FS)] = 1.0
    smoothing = np.hanning(513)
    level = np.convolve(level, smoothing / smoothing.sum(), mode="same")
    values = 5.0 * level * road / road.std() + body / body.std()
    return TimeHistory(values, FS, CONTROL_CHANNELS, ("m/s^2",) * 4)


@pytest.fixture(scope="module")
def quiet_target() -> TimeHistory:
    return quiet_stretches_target()


@pytest.fixture(scope="module")
def quiet_edit(quiet_target: TimeHistory) -> EditResult:
    return edit_target(quiet_target)


def output_samples(result: EditResult) -> list[tuple[int, int, int]]:
    """(output start, original start, length) of each kept interval."""
    return [(i.output_start, i.start, i.stop - i.start) for i in result.intervals]


def join_regions(result: EditResult, reach: int) -> list[slice]:
    return [slice(j.output - reach, j.output + reach) for j in result.joins]


def band_limited_states(values: np.ndarray, fs: float) -> dict[str, np.ndarray]:
    """Acceleration, velocity and displacement, band-limited as the inversion integrates."""
    acceleration = band_limit(values, fs)
    velocity = band_limit(np.cumsum(acceleration, axis=-1) / fs, fs)
    displacement = band_limit(np.cumsum(velocity, axis=-1) / fs, fs)
    return {"acceleration": acceleration, "velocity": velocity, "displacement": displacement}


def assert_joins_make_no_step(original: TimeHistory, result: EditResult) -> None:
    """No join has a first or second difference above the original's largest, on any
    channel, in the signal as written nor in its band-limited velocity and displacement."""
    half_blend = round(result.settings.blend * original.fs / 2)
    regions = join_regions(result, half_blend + 3)
    raw = {"signal": (original.values, result.edited.values)}
    states = {name: (before, band_limited_states(result.edited.values, original.fs)[name])
              for name, before in band_limited_states(original.values, original.fs).items()}
    for quantity, (before, after) in {**raw, **states}.items():
        for order in (1, 2):
            largest = np.abs(np.diff(before, order, axis=-1)).max(axis=-1)
            for region in regions:
                in_join = np.abs(np.diff(after[:, region], order, axis=-1)).max(axis=-1)
                assert (in_join <= largest).all(), (quantity, order, region, in_join / largest)


# -- per-window damage (rigdrive.metrics) --------------------------------------------------------

@pytest.mark.parametrize("window", [1, 7, 128, 5000])
def test_window_damage_adds_up_to_the_rainflow_damage_of_the_whole_signal(window: int) -> None:
    values = np.random.default_rng(2).standard_normal((3, 4096)).cumsum(axis=-1)
    by_window = pseudo_damage_by_window(values, window, slope=4.0)
    assert by_window.shape == (3, -(-4096 // window))
    np.testing.assert_allclose(by_window.sum(axis=-1), rainflow_damage(values, 4.0), rtol=1e-9)
    assert pseudo_damage_by_window(values[0], window).shape == (by_window.shape[1],)


def test_window_damage_of_one_big_cycle_goes_to_its_turning_points_windows() -> None:
    values = np.zeros(1000)
    values[250] = 3.0   # a rise to 3 and back: the residue 0 -> 3 -> -1 -> 0
    values[620] = -1.0
    by_window = pseudo_damage_by_window(values, 100, slope=2.0)
    # Half cycles of ranges 3, 4, 1: each half of each goes to the windows of its two ends.
    expected = np.zeros(10)
    for (start, stop), rng in (((0, 250), 3.0), ((250, 620), 4.0), ((620, 999), 1.0)):
        expected[start // 100] += 0.25 * rng**2
        expected[stop // 100] += 0.25 * rng**2
    np.testing.assert_allclose(by_window, expected)


@pytest.mark.parametrize("window", [0, -3, 2.5])
def test_window_damage_rejects_a_window_that_is_no_sample_count(window: float) -> None:
    with pytest.raises(InputError, match="window"):
        pseudo_damage_by_window(np.arange(10.0), window)  # type: ignore[arg-type]


def test_blend_weights_are_a_symmetric_smooth_cross_fade() -> None:
    weights = blend_weights(100)
    np.testing.assert_allclose(weights + weights[::-1], 1.0)
    assert (np.diff(weights) > 0).all() and 0 < weights[0] < 0.001 and weights[-1] > 0.999


# -- the edit on a target with long quiet stretches -------------------------------------------

def test_quiet_stretches_are_cut_and_the_rough_road_kept(quiet_target: TimeHistory,
                                                        quiet_edit: EditResult) -> None:
    assert quiet_edit.changed, quiet_edit.note
    rough_seconds = sum(stop - start for start, stop in ROUGH)
    kept = quiet_edit.edited.duration
    assert rough_seconds <= kept <= rough_seconds + 6.0, kept
    assert quiet_edit.edited.n_samples == sum(length for *_, length in output_samples(quiet_edit))
    for start, stop in ROUGH:
        assert any(i.start <= start * FS and stop * FS <= i.stop
                   for i in quiet_edit.intervals), (start, stop)
    assert "left as it is" not in quiet_edit.note


def test_damage_kept_by_an_independent_count_lies_within_two_percent(
        quiet_target: TimeHistory, quiet_edit: EditResult) -> None:
    original = rainflow_damage(band_limit(quiet_target.values, FS))
    edited = rainflow_damage(band_limit(quiet_edit.edited.values, FS))
    ratio = edited / original
    assert ((0.98 <= ratio) & (ratio <= 1.02)).all(), ratio
    np.testing.assert_allclose(ratio, list(quiet_edit.damage_kept.values()), rtol=1e-6)


def test_cuts_are_at_the_same_instants_on_every_channel(quiet_target: TimeHistory,
                                                       quiet_edit: EditResult) -> None:
    half_blend = round(quiet_edit.settings.blend * FS / 2)
    for output_start, start, length in output_samples(quiet_edit):
        inner = slice(half_blend, length - half_blend)
        np.testing.assert_array_equal(
            quiet_edit.edited.values[:, output_start:output_start + length][:, inner],
            quiet_target.values[:, start:start + length][:, inner])


def test_no_join_steps_in_acceleration_velocity_or_displacement(
        quiet_target: TimeHistory, quiet_edit: EditResult) -> None:
    assert len(quiet_edit.joins) == len(ROUGH) - 1
    assert_joins_make_no_step(quiet_target, quiet_edit)
    for join in quiet_edit.joins:
        assert join.step_ratio < 1.0 and join.second_difference_ratio < 1.0


def spectral_states(values: np.ndarray, fs: float) -> np.ndarray:
    """The join states as documented: band-limited acceleration integrated once and twice in
    the frequency domain inside the band, each row over its RMS; rows v0, d0, v1, d1, ..."""
    limited = band_limit(values, fs)
    omega = 2 * np.pi * np.fft.rfftfreq(limited.shape[-1], 1 / fs)
    inside = (omega >= 2 * np.pi * 0.5) & (omega <= 2 * np.pi * 50.0)
    integrate = np.divide(1.0, 1j * omega, out=np.zeros(omega.size, complex), where=inside)
    velocity_spectrum = np.fft.rfft(limited, axis=-1) * integrate
    states = [np.fft.irfft(velocity_spectrum * integrate**power, limited.shape[-1], axis=-1)
              for power in (0, 1)]
    rows = np.stack(states, axis=1).reshape(2 * values.shape[0], -1)
    return rows / np.sqrt(np.mean(rows**2, axis=-1, keepdims=True))


def test_joins_meet_where_the_low_frequency_content_agrees() -> None:
    """With a steady heave at 2.5 Hz, each side's search (half a window) spans more than half
    a period: the chosen instants match velocity and displacement much better than the
    cut's edges (leaving and entering the low-damage run at once) do."""
    target = quiet_stretches_target(heave_hz=2.5, seed=5, smooth_level=0.01)
    result = edit_target(target)
    states = spectral_states(target.values, FS)

    def mismatch(exit_at: int, entry_at: int) -> float:
        return float(np.sqrt(np.mean((states[:, exit_at] - states[:, entry_at]) ** 2)))

    assert len(result.joins) == len(ROUGH) - 1
    for join, before, after in zip(result.joins, result.intervals[:-1], result.intervals[1:],
                                   strict=True):
        assert before.stop == join.exit and after.start == join.entry
        assert join.state_mismatch == pytest.approx(mismatch(join.exit, join.entry), abs=0.02)
    half_blend = round(result.settings.blend * FS / 2)
    edges = [mismatch(round(stop * FS) + half_blend, round(start * FS) - half_blend)
             for (_, stop), (start, _) in itertools.pairwise(ROUGH)]
    chosen = [j.state_mismatch for j in result.joins]
    assert np.mean(chosen) < 0.5 * np.mean(edges), (chosen, edges)


def test_lower_share_keeps_less_time_and_still_its_share() -> None:
    """A road whose roughness rises and falls: a lower share cuts more of it, until every
    stretch of low damage (at most half the mean damage per second) is cut."""
    rng = np.random.default_rng(11)
    n = round(90 * FS)
    road_filter = signal.butter(2, [2.0, 30.0], btype="bandpass", fs=FS, output="sos")
    road = signal.sosfilt(road_filter, rng.standard_normal((2, n)), axis=-1)
    level = 0.3 + np.abs(np.sin(2 * np.pi * np.arange(n) / FS / 30.0))
    target = TimeHistory(level * road / road.std(), FS, ("acc_z_FL", "acc_z_RR"))
    original = rainflow_damage(band_limit(target.values, FS))
    kept = {}
    for share in (0.98, 0.9, 0.7):
        result = edit_target(target, EditSettings(keep_damage=share))
        ratio = rainflow_damage(band_limit(result.edited.values, FS)) / original
        assert (ratio >= share).all() and (ratio <= 1.02).all(), (share, ratio)
        kept[share] = result.edited.duration
    assert kept[0.7] <= kept[0.9] < kept[0.98] < target.duration, kept
    # Stretches of up to the mean damage per second may go too: then a lower share cuts more.
    bolder = edit_target(target, EditSettings(keep_damage=0.7, low_damage=1.0))
    ratio = rainflow_damage(band_limit(bolder.edited.values, FS)) / original
    assert bolder.edited.duration < kept[0.7] and (ratio >= 0.7).all(), ratio


def test_selected_channels_alone_decide(quiet_target: TimeHistory) -> None:
    """A channel left out of --channels is cut with the others but its damage is not asked
    for: a loud burst on it alone is cut away."""
    values = quiet_target.values.copy()
    burst = slice(round(55 * FS), round(60 * FS))
    values[3, burst] += 20.0 * np.sin(2 * np.pi * 8.0 * np.arange(5 * round(FS)) / FS)
    target = quiet_target.with_values(values)
    only_front = edit_target(target, EditSettings(channels=("acc_z_FL", "acc_z_FR")))
    assert only_front.channels == ("acc_z_FL", "acc_z_FR")
    assert set(only_front.damage_kept) == {"acc_z_FL", "acc_z_FR"}
    assert only_front.edited.n_channels == 4
    assert not any(i.start <= 57 * FS < i.stop for i in only_front.intervals)
    every = edit_target(target)
    assert any(i.start <= 57 * FS < i.stop for i in every.intervals)


# -- targets left as they are -------------------------------------------------------------------

def test_target_without_low_damage_stretch_is_left_as_it_is() -> None:
    t = np.arange(round(60 * FS)) / FS
    sine = np.vstack([3.0 * np.sin(2 * np.pi * 7.0 * t + phase) for phase in (0.0, 1.0)])
    target = TimeHistory(sine, FS, ("acc_z_FL", "acc_z_FR"))
    result = edit_target(target)
    assert not result.changed
    assert "left as it is" in result.note and "no low-damage stretch" in result.note
    np.testing.assert_array_equal(result.edited.values, target.values)
    assert result.damage_kept == {"acc_z_FL": 1.0, "acc_z_FR": 1.0}
    assert result.joins == () and [(i.start, i.stop) for i in result.intervals] == [
        (0, target.n_samples)]
    assert result.summary()["changed"] is False


def test_keeping_all_damage_cuts_nothing(quiet_target: TimeHistory) -> None:
    result = edit_target(quiet_target, EditSettings(keep_damage=1.0))
    assert not result.changed and "left as it is" in result.note
    np.testing.assert_array_equal(result.edited.values, quiet_target.values)


# -- settings and channels ----------------------------------------------------------------------

@pytest.mark.parametrize(("settings", "message"), [
    ({"keep_damage": 0.0}, "keep_damage"), ({"keep_damage": 1.2}, "keep_damage"),
    ({"window": 0.0}, "window"), ({"blend": -0.1}, "blend"), ({"lead": -1.0}, "lead"),
    ({"min_cut": 0.1, "blend": 0.1}, "min_cut must be at least twice the blend"),
    ({"slope": 0.0}, "slope"), ({"keep_damage": float("nan")}, "keep_damage"),
    ({"low_damage": 0.0}, "low_damage"), ({"low_damage": 1.5}, "low_damage"),
    ({"channels": ()}, "channels"),
])
def test_bad_settings_are_refused_by_name(settings: dict[str, object], message: str) -> None:
    with pytest.raises(EditError, match=message):
        EditSettings(**settings)  # type: ignore[arg-type]


def test_bad_channels_and_short_targets_are_refused(quiet_target: TimeHistory) -> None:
    with pytest.raises(EditError, match=r"acc_z_XX not in the target; it has acc_z_FL"):
        edit_target(quiet_target, EditSettings(channels=("acc_z_FL", "acc_z_XX")))
    silent = TimeHistory(np.vstack([quiet_target.values[0], np.full(quiet_target.n_samples,
                                                                    9.81)]),
                         FS, ("acc_z_FL", "speed"))
    with pytest.raises(EditError, match="speed have no content in the band"):
        edit_target(silent, EditSettings(channels=("acc_z_FL", "speed")))
    assert edit_target(silent).channels == ("acc_z_FL",)  # by default it is left out
    with pytest.raises(EditError, match="at least two windows"):
        edit_target(quiet_target.with_values(quiet_target.values[:, :700]))
    with pytest.raises(InputError, match="band"):
        edit_target(quiet_target, EditSettings(band=(5.0, 2.0)))


# -- files: short target, kept intervals, summary -------------------------------------------------

def test_written_target_csv_and_summary_agree_and_load_back(
        tmp_path: Path, quiet_target: TimeHistory, quiet_edit: EditResult) -> None:
    source = drivefiles.write_csv(quiet_target, tmp_path / "field.csv")
    before = source.read_bytes()
    short = tmp_path / "short.csv"
    written = write_edited(quiet_edit, short, source=source)
    assert source.read_bytes() == before
    back = drivefiles.read(short)
    np.testing.assert_allclose(back.values, quiet_edit.edited.values, rtol=1e-9, atol=1e-12)
    loaded = load_edit_summary(short)
    assert loaded == json.loads(json.dumps(written))
    assert loaded is not None and loaded["source"]["path"] == str(source)
    assert loaded["time"]["kept_s"] == pytest.approx(back.duration)
    assert loaded["damage_kept"] == pytest.approx(quiet_edit.damage_kept)
    assert loaded["limits"] == {"checked": False,
                                "note": "no model given: the rig's limits were not checked"}
    rows = intervals_path(short).read_text().splitlines()
    assert rows[0].startswith("stretch,start [s],stop [s]")
    kept = np.array([[float(x) for x in row.split(",")] for row in rows[1:]])
    expected = np.array([[i.start / FS, i.stop / FS] for i in quiet_edit.intervals])
    np.testing.assert_allclose(kept[:, 1:3], expected, atol=1e-6)
    np.testing.assert_allclose(kept[:, 4], [i.output_start / FS for i in quiet_edit.intervals],
                               atol=1e-6)
    assert set(loaded["envelope"]) == set(quiet_target.names)
    assert len(loaded["joins"]) == len(quiet_edit.joins)


def test_summary_of_a_changed_or_foreign_file_is_refused(tmp_path: Path,
                                                         quiet_edit: EditResult) -> None:
    short = tmp_path / "short.csv"
    assert load_edit_summary(short) is None
    write_edited(quiet_edit, short)
    assert load_edit_summary(short) is not None
    short.write_text(short.read_text() + "\n")
    with pytest.raises(EditSummaryError, match="changed after editing"):
        load_edit_summary(short)
    summary_path(short).write_text("{ not json")
    with pytest.raises(EditSummaryError, match="unreadable"):
        load_edit_summary(short)
    summary_path(short).write_text(json.dumps({"format": "something else"}))
    with pytest.raises(EditSummaryError, match="not a rigdrive editing summary"):
        load_edit_summary(short)
    plain = tmp_path / "plain.csv"
    drivefiles.write_csv(quiet_edit.edited, plain)
    assert load_edit_summary(plain) is None


def test_writing_over_the_source_or_an_unknown_format_is_refused(
        tmp_path: Path, quiet_target: TimeHistory, quiet_edit: EditResult) -> None:
    source = drivefiles.write_csv(quiet_target, tmp_path / "field.csv")
    before = source.read_bytes()
    with pytest.raises(InputError, match="would overwrite the input"):
        write_edited(quiet_edit, tmp_path / "." / "field.csv", source=source)
    with pytest.raises(InputError, match=r"cannot be written as '\.mf4'"):
        write_edited(quiet_edit, tmp_path / "short.mf4", source=source)
    assert source.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["field.csv"]


# -- limits ---------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def model() -> RigModel:
    return load_model("mid_size_tractor")


def test_limits_are_checked_on_the_inverted_edited_target(model: RigModel) -> None:
    small = quiet_stretches_target(duration=60.0, seed=7)
    gentle = small.with_values(0.05 * small.values)
    result = edit_target(gentle, model=model)
    assert result.changed and result.limits is not None and not result.limits.violations
    assert all(0 < result.limits.edited_usage[q] <= 1.0 for q in ("stroke", "velocity",
                                                                   "acceleration"))
    summary = result.summary()["limits"]
    assert summary["checked"] and summary["within"] and summary["model"] == model.name
    with pytest.raises(DriveLimitError, match=r"edited target's drive leaves the rig's limits "
                                              r"\(so does the original's\): drive_FL"):
        edit_target(small, model=model)


# -- the Belgian-block recording ------------------------------------------------------------------

def test_belgian_block_keeps_its_damage_in_less_time(
        interop: Callable[[str], Path]) -> None:
    recording = drivefiles.read(interop(BELGIAN_BLOCK))
    result = edit_target(recording)
    assert result.changed, result.note
    assert result.kept_fraction < 0.9, result.kept_fraction
    original = rainflow_damage(band_limit(recording.values, recording.fs))
    edited = rainflow_damage(band_limit(result.edited.values, recording.fs))
    ratio = edited / original
    assert ((0.98 <= ratio) & (ratio <= 1.02)).all(), ratio
    assert_joins_make_no_step(recording, result)
    looser = edit_target(recording, EditSettings(keep_damage=0.9))
    assert looser.kept_fraction < result.kept_fraction
    # Cut windows are those of little damage: what is kept does more damage per second.
    assert all(r > 1.0 for r in result.rms_ratio.values())
    assert pseudo_damage(band_limit(result.edited.values, recording.fs)).shape == (6,)
