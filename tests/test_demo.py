"""Tests of the capture demo (``sb3-cher demo``, ``sb3_cher.demo``)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sb3_cher.cli import main as cli_main
from sb3_cher.demo import demo_main


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--rotation-source", "lidar"], "unknown --rotation-source"),
        (["--scan", "camera"], "unknown --scan"),
        (["--spin-rate", "-1"], "--spin-rate"),
        (["--frame-drop", "1.5"], "--frame-drop"),
        (["--steps", "500"], "at most 200"),
        (["--steps", "4", "--horizon", "2"], "at least 4 x --horizon"),
        (["--gif-every", "-2"], "--gif-every"),
    ],
)
def test_bad_options_raise(argv, message, tmp_path):
    with pytest.raises(ValueError, match=message):
        demo_main([*argv, "--output", str(tmp_path)])


def test_demo_writes_report_plots_and_gif_and_survives_failed_scans(tmp_path, capsys):
    """A short real run through the CLI, with a quarter of the scans failing (the filter coasts)."""
    out = tmp_path / "demo"
    argv = ["demo", "--quick", "--steps", "16", "--spin-rate", "2.0", "--frame-drop", "0.25"]
    argv += ["--gif-every", "4", "--snapshots", "3", "--output", str(out)]
    assert cli_main(argv) == 0
    printed = capsys.readouterr().out
    assert "spin axis" in printed and "Success:" in printed and str(out.resolve()) in printed
    # The report says what ran: the learned estimator on LiDAR views, and where the estimates came from.
    assert "Perception: LiDAR scans" in printed and "PoseEstimator.pretrained('hybrid')" in printed
    assert "from ICP" in printed and "network calls" in printed and "scans dropped out" in printed
    for name in ("report.md", "report.json", "errors.png", "snapshots.png", "tracking.gif"):
        assert (out / name).stat().st_size > 500, name
    record = json.loads((out / "report.json").read_text())
    assert len(record["e1"]) == len(record["e2"]) == 16
    assert record["metrics"]["failed_estimates"] >= 1  # reported, not fatal
    counts = record["estimates"]
    assert counts["dropouts"] >= 1 and counts["icp_estimates"] + counts["network_estimates"] >= 8
    assert f"{counts['dropouts']} scans dropped out" in printed
    # Even with failed scans, the estimated spin is close to the truth after 0.8 s.
    assert record["spin_rate_true"] == pytest.approx(2.0)
    assert record["spin_rate_estimate"] == pytest.approx(2.0, rel=0.05)
    assert record["axis_error_deg"] < 3.0
    assert np.all(np.isfinite(record["e1"]))
