"""Time ``rigdrive.metrics.compare`` on what one iteration compares: 8 channels x 10 min at 1024 Hz.

Baseline, in the same run: the independent ``rainflow`` package (``rainflow.count_cycles``) on
the same band-limited signals, target and response. Prints median-of-3 times and ratios.

Run: ``.venv/bin/python benchmarks/bench_metrics.py``
"""

from __future__ import annotations

import numpy as np
import rainflow
from _timing import REPEATS, median_seconds
from scipy import signal

from drivefiles import TimeHistory
from rig_models import ACCELERATION_CHANNELS, GRAVITY
from rigdrive.metrics import DEFAULT_BAND, band_limit, compare, psd_ratio_db, pseudo_damage

FS = 1024.0
DURATION = 600.0
N_CHANNELS = 8
SLOPE = 5.0


def field_like_signals(seed: int) -> np.ndarray:
    """Random accelerations with most power at 1-20 Hz, an offset and some broadband noise."""
    rng = np.random.default_rng(seed)
    n_samples = round(DURATION * FS)
    sos = signal.butter(2, [1.0, 20.0], btype="bandpass", fs=FS, output="sos")
    road = signal.sosfilt(sos, rng.standard_normal((N_CHANNELS, n_samples)), axis=-1)
    return np.asarray(3.0 * road / road.std() + 0.05 * rng.standard_normal(road.shape)
                      + GRAVITY)


def main() -> None:
    names = ACCELERATION_CHANNELS
    target_values = field_like_signals(seed=1)
    response_values = 1.05 * target_values + 0.2 * field_like_signals(seed=2)
    target = TimeHistory(target_values, FS, names)
    response = TimeHistory(response_values, FS, names)
    print(f"{N_CHANNELS} channels x {DURATION:.0f} s at {FS:.0f} Hz "
          f"({target.n_samples} samples each), median of {REPEATS}")

    limited = band_limit(np.concatenate((target_values, response_values)), FS, DEFAULT_BAND)

    def rainflow_baseline() -> list[float]:
        return [sum(count * rng**SLOPE for rng, count in rainflow.count_cycles(row))
                for row in limited]

    # Same cycles, same damage: the baseline is a fair comparison, not a different count.
    ours = pseudo_damage(limited, SLOPE)
    np.testing.assert_allclose(ours, rainflow_baseline(), rtol=1e-9)
    n_turns = int(np.count_nonzero(np.diff(np.sign(np.diff(limited[0]))))) + 2

    t_compare = median_seconds(lambda: compare(target, response, slope=SLOPE))
    both = np.concatenate((target_values, response_values))
    t_band = median_seconds(lambda: band_limit(both, FS))
    t_damage = median_seconds(lambda: pseudo_damage(limited, SLOPE))
    t_psd = median_seconds(lambda: psd_ratio_db(target, response))
    t_baseline = median_seconds(rainflow_baseline)

    print(f"  turning points per band-limited channel: ~{n_turns}")
    print(f"  compare (band limit + RMS + pyLife damage):  {t_compare:8.3f} s")
    print(f"    band_limit of target and response:       {t_band:8.3f} s")
    print(f"    pseudo_damage, pyLife, 16 signals:        {t_damage:8.3f} s")
    print(f"  psd_ratio_db:                               {t_psd:8.3f} s")
    print(f"  baseline rainflow.count_cycles, 16 signals: {t_baseline:8.3f} s")
    print(f"  ratio rainflow package / pyLife damage:     {t_baseline / t_damage:8.1f} x")
    print(f"  ratio rainflow package / whole compare:     {t_baseline / t_compare:8.1f} x")


if __name__ == "__main__":
    main()
