"""Time ``rigdrive.editing.edit_target`` on one hour x 8 channels at 1024 Hz.

The target alternates rough and smooth road (stretches of 5-60 s, smooth at 10 % of the rough
level) with body motion all along, so that there is much to cut. Baseline, in the same run:
one rainflow count of the whole band-limited target (``rigdrive.metrics.pseudo_damage``)
and the band limit itself, the two passes any damage-based edit needs at least once.
Prints median-of-3 times, the ratios, the time kept, the damage kept per channel and the
memory one edit allocates at its peak (tracemalloc, in a fourth run).

Run: ``.venv/bin/python benchmarks/bench_edit.py``
"""

from __future__ import annotations

import tracemalloc

import numpy as np
from _timing import REPEATS, median_run
from scipy import signal

from drivefiles import TimeHistory
from rigdrive.editing import edit_target
from rigdrive.metrics import band_limit, pseudo_damage

FS = 1024.0
DURATION = 3600.0
N_CHANNELS = 8


def field_like_target(seed: int = 1) -> TimeHistory:
    rng = np.random.default_rng(seed)
    n = round(DURATION * FS)
    road_filter = signal.butter(2, [2.0, 30.0], btype="bandpass", fs=FS, output="sos")
    road = signal.sosfilt(road_filter, rng.standard_normal((N_CHANNELS, n)), axis=-1)
    body_filter = signal.butter(2, [0.6, 2.5], btype="bandpass", fs=FS, output="sos")
    body = signal.sosfilt(body_filter, rng.standard_normal((N_CHANNELS, n)), axis=-1)
    level = np.empty(n)
    start, rough = 0, True
    while start < n:
        stop = min(n, start + round(rng.uniform(5.0, 60.0) * FS))
        level[start:stop] = 1.0 if rough else 0.1
        start, rough = stop, not rough
    values = 4.0 * level * road / road.std() + body / body.std()
    names = tuple(f"acc_{axis}_{wheel}" for axis in "zy" for wheel in ("FL", "FR", "RL", "RR"))
    return TimeHistory(values, FS, names, ("m/s^2",) * N_CHANNELS)


def main() -> None:
    target = field_like_target()
    print(f"{N_CHANNELS} channels x {DURATION:.0f} s at {FS:.0f} Hz "
          f"({target.n_samples} samples each), median of {REPEATS}")
    t_band, limited = median_run(lambda: band_limit(target.values, FS))
    t_count, _ = median_run(lambda: pseudo_damage(limited))
    t_edit, result = median_run(lambda: edit_target(target))
    baseline = t_band + t_count
    print(f"  edit_target (whole edit, {result.rounds} rounds):   {t_edit:8.2f} s")
    print(f"  baseline band_limit of the target:          {t_band:8.2f} s")
    print(f"  baseline rainflow count (pyLife) of it:     {t_count:8.2f} s")
    print(f"  ratio edit / (band limit + one count):      {t_edit / baseline:8.1f} x")
    print(f"  real time / edit time:                      {DURATION / t_edit:8.0f} x")
    print(f"  time kept: {result.edited.duration:.0f} s of {DURATION:.0f} s "
          f"({100 * result.kept_fraction:.1f} %), {len(result.joins)} joins")
    damage = np.array(list(result.damage_kept.values()))
    print(f"  damage kept per channel: {damage.min():.4f} to {damage.max():.4f}")
    del result
    tracemalloc.start()
    edit_target(target)
    peak = tracemalloc.get_traced_memory()[1] / 2**20
    tracemalloc.stop()
    print(f"  memory traced during one edit: {peak:.0f} MiB at the peak "
          f"(the target itself: {target.values.nbytes / 2**20:.0f} MiB)")


if __name__ == "__main__":
    main()
