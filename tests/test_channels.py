"""Channel names and units: DESIGN.md's table, spelled once, used by every producer."""

from __future__ import annotations

import pytest

from rig_models import (
    ACCELERATION_CHANNELS,
    CONTROL_CHANNELS,
    DRIVE_CHANNELS,
    LATERAL_CHANNELS,
    PAN_CHANNELS,
    RESPONSE_CHANNELS,
    RESPONSE_UNITS,
    channel_quantity,
    force_input_model,
    is_rigdrive_channel,
    load_model,
    pan_input_model,
)


def test_the_names_are_those_other_programs_read() -> None:
    # Written out once here on purpose: files, DBC users and scripts rely on these spellings.
    assert DRIVE_CHANNELS == ("drive_FL", "drive_FR", "drive_RL", "drive_RR")
    assert CONTROL_CHANNELS == ("acc_z_FL", "acc_z_FR", "acc_z_RL", "acc_z_RR")
    assert LATERAL_CHANNELS == ("acc_y_FL", "acc_y_FR", "acc_y_RL", "acc_y_RR")
    assert PAN_CHANNELS == ("pan_FL", "pan_FR", "pan_RL", "pan_RR")
    assert RESPONSE_CHANNELS == CONTROL_CHANNELS + LATERAL_CHANNELS + PAN_CHANNELS
    assert RESPONSE_UNITS == ("m/s^2",) * 8 + ("m",) * 4
    assert ACCELERATION_CHANNELS == RESPONSE_CHANNELS[:8]


@pytest.mark.parametrize(("name", "expected"), [
    ("acc_z_FL", ("acceleration", "m/s^2")), ("acc_y_RR", ("acceleration", "m/s^2")),
    ("acc_x_FL", ("acceleration", "m/s^2")),  # any axis a channel map names
    ("drive_RL", ("length", "m")), ("pan_FR", ("length", "m")), ("Temp1", None),
    ("force_x_FL", None),
])
def test_channel_quantity_by_prefix(name: str, expected: tuple[str, str] | None) -> None:
    assert channel_quantity(name) == expected


def test_own_channel_names_are_exactly_the_table() -> None:
    assert all(is_rigdrive_channel(n) for n in DRIVE_CHANNELS + RESPONSE_CHANNELS)
    for other in ("acc_z_ML", "acc_x_FL", "drive_fl", "pan_", "Temp1", "force_x_FL"):
        assert not is_rigdrive_channel(other)


def test_the_linear_model_takes_and_gives_the_same_names() -> None:
    model = load_model("mid_size_tractor")
    assert tuple(pan_input_model(model).input_labels) == PAN_CHANNELS
    outputs = force_input_model(model).output_labels
    assert tuple(outputs[-len(ACCELERATION_CHANNELS):]) == ACCELERATION_CHANNELS
