"""benchmarks/bin_metrics.py: per-member means over env-step bins, random-phase rows left out."""

import json
import os
import sys

import pytest

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
import bin_metrics  # noqa: E402


def _run(tmp_path):
    """Two members, rows every 40 env steps to 200; member 1's first two rows are random."""
    rows = []
    for t in range(5):
        rows.append({"env_steps": 40 * (t + 1), "train_success": [0.1 * t, 1.0 - 0.1 * t],
                     "entropy": [5.0, float("nan") if t == 3 else 4.0],
                     "random_phase": [0.0, 1.0 if t < 2 else 0.0]})
    with open(tmp_path / "metrics.jsonl", "w") as f:
        f.write("\n".join(json.dumps(r) for r in rows) + "\n")
    with open(tmp_path / "config.json", "w") as f:
        json.dump({"members": ["a/seed0", "b/seed0"]}, f)
    return str(tmp_path)


def test_bins_average_each_member_without_its_random_rows(tmp_path):
    labels, rows = bin_metrics.load_rows(_run(tmp_path))
    assert labels == ["a/seed0", "b/seed0"]
    table = bin_metrics.bin_table(labels, rows, 100, ["train_success", "entropy"])
    # bins [0, 100): steps 40, 80; [100, 200): 120, 160; [200, 200]: 200 (ends at the last row)
    assert [(s, e, i) for s, e, i, _ in table] == [(0, 100, 0), (0, 100, 1), (100, 200, 0),
                                                   (100, 200, 1), (200, 200, 0), (200, 200, 1)]
    means = [m for *_, m in table]
    assert means[0]["train_success"] == pytest.approx(0.05)  # (0.0 + 0.1) / 2
    assert means[1] == {"train_success": None, "entropy": None}  # member 1 random in bin 0
    assert means[2]["train_success"] == pytest.approx(0.25)
    assert means[3]["train_success"] == pytest.approx(0.75)  # (0.8 + 0.7) / 2
    assert means[3]["entropy"] == pytest.approx(4.0)  # the NaN row is skipped, not averaged
    kept = bin_metrics.bin_table(labels, rows, 100, ["train_success"], keep_random=True)
    assert kept[1][3]["train_success"] == pytest.approx(0.95)  # (1.0 + 0.9) / 2
    text = bin_metrics.markdown(labels, table, ["train_success", "entropy"])
    assert "| 0-100 | b/seed0 | - | - |" in text and "| 100-200 | b/seed0 | 0.75 | 4.00 |" in text


def test_bad_input_names_the_field(tmp_path):
    run = _run(tmp_path)
    labels, rows = bin_metrics.load_rows(run)
    with pytest.raises(ValueError, match="metrics.*success_rate"):
        bin_metrics.bin_table(labels, rows, 100, ["success_rate"])
    with pytest.raises(ValueError, match="bin.*0"):
        bin_metrics.bin_table(labels, rows, 0, ["entropy"])
    with pytest.raises(ValueError, match="run_dir"):
        bin_metrics.load_rows(str(tmp_path / "missing"))


def test_gzipped_metrics_read_as_the_plain_file(tmp_path):
    """Committed results keep large runs as metrics.jsonl.gz: the same rows come back."""
    import gzip
    import shutil

    (tmp_path / "plain").mkdir()
    plain = _run(tmp_path / "plain")
    labels, rows = bin_metrics.load_rows(plain)
    packed = tmp_path / "packed"
    packed.mkdir()
    shutil.copy(os.path.join(plain, "config.json"), packed / "config.json")
    with open(os.path.join(plain, "metrics.jsonl"), "rb") as src, \
            gzip.open(packed / "metrics.jsonl.gz", "wb") as dst:
        shutil.copyfileobj(src, dst)
    labels_gz, rows_gz = bin_metrics.load_rows(str(packed))
    assert labels_gz == labels
    assert json.dumps(rows_gz) == json.dumps(rows) and len(rows_gz) == 5
