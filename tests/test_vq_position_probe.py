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


def test_far_landmark_reads_tell_a_code_that_mixes_places_from_pure_ones():
    """Code 0 holds near and far candidates (its random pick the near one, its vector nearest
    the far one); code 1 only far ones; code 2 none. Far images on codes 0, 1 and 2."""
    cand_codes = np.array([0, 0, 1, 1])
    cand_d2 = np.array([0.5, 0.1, 0.2, 0.3])
    cand_xy = np.array([[0.0, 0.0], [8.0, 8.0], [0.0, 16.0], [1.0, 16.0]])
    cand_near = np.array([True, False, False, False])
    random_pick = np.array([0, 3, -1])
    far_codes = np.array([0, 0, 1, 2])
    far_xy = np.array([[8.0, 8.0], [8.0, 9.0], [0.0, 16.0], [4.0, 16.0]])
    r = probe.far_landmark_reads(cand_codes, cand_d2, cand_xy, cand_near, random_pick, far_codes,
                                 far_xy, near_codes=np.array([0, 0]))
    assert r["far_codes"] == 3 and r["far_codes_shared"] == 1
    assert r["far_no_landmark"] == pytest.approx(0.25)
    # random: code 0 -> (0, 0), code 1 -> (1, 16); distances 11.31, 12.04, 1.0
    assert r["far_to_landmark_random"] == pytest.approx(np.hypot(8, 8))
    assert r["far_landmark_near_random"] == pytest.approx(2 / 3)
    assert r["landmarks_far_random"] == 1
    # nearest: code 0 -> (8, 8), code 1 -> (0, 16); distances 0, 1, 0
    assert r["far_to_landmark_nearest"] == pytest.approx(0.0)
    assert r["far_landmark_near_nearest"] == pytest.approx(0.0)
    assert r["landmarks_far_nearest"] == 2


def test_bad_near_share_is_refused_naming_the_flag():
    with pytest.raises(ValueError, match="--near-share: must lie strictly between 0 and 1"):
        probe.main(["--near-share", "1.0"])
