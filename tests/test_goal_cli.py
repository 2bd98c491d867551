"""``companion --goal N,E``: a bad or outside goal is refused before any link is opened."""

from __future__ import annotations

from companion.cli import main


def test_goal_outside_the_area_is_refused_naming_it(capsys):
    assert main(["--goal", "12,0", "--no-log", "--udp", "127.0.0.1:0"]) == 2
    err = capsys.readouterr().err
    assert "--goal 12,0" in err and "north 12 m, east 0 m" in err and "outside" in err


def test_goal_that_is_not_two_numbers_is_refused(capsys):
    assert main(["--goal", "north", "--no-log", "--udp", "127.0.0.1:0"]) == 2
    assert "expected N,E" in capsys.readouterr().err


def test_a_baud_rate_of_zero_is_refused(capsys):
    try:
        main(["--baud", "0", "--serial", "/dev/null", "--no-log"])
    except SystemExit as exc:  # argparse's own exit: the flag named, before any device opens
        assert exc.code == 2
    assert "argument --baud: expected a positive integer, got 0" in capsys.readouterr().err
