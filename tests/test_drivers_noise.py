"""The simulated ADXL345's noise, measured from its own stream through the driver, against the datasheet."""

import numpy as np
import pytest
from scipy.signal import welch

from drivers.bench import BenchConfig, open_bench

DATASHEET = {"x": 290e-6, "y": 290e-6, "z": 430e-6}  # g/√Hz, typical, at 3200 Hz ODR


@pytest.fixture(scope="module")
def resting_stream():
    bench = open_bench("sim", BenchConfig(generators="scpi", speed=20.0))
    try:
        acc = bench.accelerometer
        acc.start_stream()
        blocks, n = [], 0
        while n < 4 * 3200:
            b = acc.read_block()
            blocks.append(b.g)
            n += len(b.g)
        assert acc.frames_corrupt == 0 and acc.samples_lost_line == 0
        return np.concatenate(blocks)[: 4 * 3200]
    finally:
        bench.close()


@pytest.mark.parametrize("axis", ["x", "y", "z"])
def test_noise_density_matches_datasheet_within_20_percent(resting_stream, axis):
    a = resting_stream[:, "xyz".index(axis)]
    f, psd = welch(a - a.mean(), fs=3200.0, nperseg=1024)
    band = (f > 20) & (f < 1500)
    density = np.sqrt(np.mean(psd[band]))  # one-sided, g/√Hz
    assert density == pytest.approx(DATASHEET[axis], rel=0.20)
    # white: the low and the high half of the band agree
    lo, hi = band & (f < 700), band & (f >= 700)
    assert np.mean(psd[lo]) == pytest.approx(np.mean(psd[hi]), rel=0.2)


def test_rest_reads_one_g_on_z_and_lsb_quantised(resting_stream):
    z = resting_stream[:, 2]
    assert z.mean() == pytest.approx(1.0, abs=0.002)
    assert np.std(z) == pytest.approx(430e-6 * np.sqrt(1600), rel=0.1)  # ≈ 17 mg rms
    counts = resting_stream / 0.0039
    assert np.allclose(counts, np.round(counts), atol=1e-9)
