"""benchmarks/vq_position_probe.py: the x-y purity of a code assignment, and its bad input."""
import os
import sys

import numpy as np
import pytest

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
import vq_position_probe as probe  # noqa: E402


def test_xy_r2_is_one_for_codes_of_one_place_and_zero_for_one_code():
    rng = np.random.default_rng(0)
    places = rng.uniform(-8, 8, (6, 2))
    codes = np.repeat(np.arange(6), 20)
    xy = places[codes]
    assert probe.xy_r2(xy, codes) == (pytest.approx(1.0), pytest.approx(0.0))
    r2, within = probe.xy_r2(xy, np.zeros(len(xy), int))
    assert r2 == pytest.approx(0.0)
    assert within == pytest.approx(np.mean(np.linalg.norm(xy - xy.mean(0), axis=1)))
    # two codes splitting the places left / right keep the variance between the halves
    half = (xy[:, 0] > np.median(places[:, 0])).astype(int)
    assert 0.0 < probe.xy_r2(xy, half)[0] < 1.0


@pytest.mark.parametrize("flag", ["--samples", "--updates", "--eval-every"])
def test_bad_counts_are_refused_naming_the_flag(flag):
    with pytest.raises(ValueError, match=flag):
        probe.main([flag, "0"])


def test_fewer_samples_than_codes_is_refused_before_any_rendering():
    with pytest.raises(ValueError, match="--samples: must be at least the preset's num_codes"):
        probe.main(["--samples", "100"])
