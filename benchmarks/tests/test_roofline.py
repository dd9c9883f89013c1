"""benchmarks.roofline refuses bad arguments before it measures anything."""

import sys

import pytest

from benchmarks import roofline


@pytest.mark.parametrize("argv", [["--against-grid", "-1"],
                                  ["--against-grid", "32", "--rounds", "1"]])
def test_bad_arguments_are_refused_before_any_measurement(monkeypatch, capsys, argv):
    monkeypatch.setattr(sys, "argv", ["roofline", *argv])
    with pytest.raises(SystemExit) as exit_info:
        roofline.main()
    assert exit_info.value.code == 2
    assert "--against-grid must be >= 0 and --rounds >= 2" in capsys.readouterr().err
