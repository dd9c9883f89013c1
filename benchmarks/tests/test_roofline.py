"""benchmarks.roofline refuses bad arguments before it measures anything."""

import sys

import pytest

from benchmarks import roofline


@pytest.mark.parametrize(("argv", "message"), [
    (["--against-grid", "-1"], "must be >= 0 and --rounds >= 2"),
    (["--against-grid", "32", "--rounds", "1"], "must be >= 0 and --rounds >= 2"),
    (["--train-seconds", "-5", "--against", "ppo.map_pool=2"], "must be >= 0"),
    (["--train-seconds", "30"], "--train-seconds needs --against"),
])
def test_bad_arguments_are_refused_before_any_measurement(monkeypatch, capsys, argv, message):
    monkeypatch.setattr(sys, "argv", ["roofline", *argv])
    with pytest.raises(SystemExit) as exit_info:
        roofline.main()
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_a_bad_override_is_one_line(monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["roofline", "--against", "ppo.map_pool=3"])
    with pytest.raises(SystemExit) as exit_info:
        roofline.main()
    assert "ppo.map_pool: must be 1, 2 or 4" in str(exit_info.value)
